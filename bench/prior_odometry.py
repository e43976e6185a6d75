"""A trained prior on short footage, scored on pose: the README's own-frames recipe (`bench/own_footage.py` reads it
from the README) on the 51 real frames of KITTI odometry 06 (`shared/fixtures/kitti_odometry`, a folder of frames with
their K, as a user has them), trained from scratch and from the networks of a run on other real footage (`--init`: the
KITTI-360 slice run `kitti360-stop` of `bench/own_footage.py`), each scored by `eval-pose` on the same 51 frames
against the sequence's ground-truth poses, beside the five-point baseline (`prepare --cache-at-full-resolution`).
The frames have no depth ground truth; the depth side of the same question is `bench/own_footage.py`'s +prior rows.

    python bench/prior_odometry.py --init runs/own-footage/kitti360-stop/run [--out runs/prior-odometry] \\
        [--results results/prior-odometry] [--steps 1500] [--seeds 0 1]

Writes results.csv and meta.json (date, commit, CPU, minutes) to --out and --results; one row per start (`scratch`,
`prior`) and seed (`train --seed`: the data order, the augmentation and the initial weights of the layers the prior
does not set): steps, minutes of training, and of `eval-pose` on 06 (3-frame snippets): `ate` (the SfMLearner protocol,
m, each snippet scaled to the ground truth), `re` (rotation error, rad), `atde` (translation direction, rad), the
five-point baseline's `fivepoint_atde` and the network's on the same pairs (`model_atde_fivepoint_pairs`), `t_err`
(KITTI's drift, %, over the lengths that fit: 51 frames hold few) and `n_snippets`. A start trained before (its
eval JSON there) is not trained again. Runs with one torch thread.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from epipolar_sfm.core import atomic_path, fixture   # noqa: E402
import own_footage as of                              # noqa: E402

SEQ = "06"
COLUMNS = ["start", "seed", "init", "steps", "minutes", "ate", "re", "atde", "fivepoint_atde", "model_atde_fivepoint_pairs",
           "t_err", "n_snippets"]


def odometry_K(calib: Path) -> list:
    "fx, fy, cx, cy of camera 0 (P0) of a KITTI odometry calib.txt (`kitti.odometry_camera`)."
    from epipolar_sfm.kitti import odometry_camera
    try: K = odometry_camera(calib, "image_0")[0]
    except ValueError as e:
        raise ValueError(f"{calib}: expected a line 'P0: ' with 12 numbers (a KITTI odometry calib.txt): {e}") from None
    return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]


def make_footage(out: Path, src: Path | None = None) -> tuple:
    """(frames folder, K, odometry root) under `out`: the frames of sequence 06 of `src` (default the fixture) as a
    folder of your own frames (hard links, else copies), and an odometry-layout view of the same files with calib.txt
    and the poses, which `eval-pose` and the five-point baseline read."""
    src = Path(src) if src is not None else fixture("kitti_odometry")
    if src is None or not (src / "sequences" / SEQ / "image_0").is_dir():
        raise FileNotFoundError("fixture kitti_odometry (sequences/06/image_0, poses/06.txt) not found: put the shared "
                                "fixtures beside the repository, or pass --source")
    frames, odo = out / "frames", out / "odometry"
    seq = odo / "sequences" / SEQ
    for d in (frames, seq / "image_0", odo / "poses"): d.mkdir(parents=True, exist_ok=True)
    for f in sorted((src / "sequences" / SEQ / "image_0").glob("*.png")):
        for dst in (frames / f.name, seq / "image_0" / f.name):
            if dst.exists(): continue
            try: os.link(f, dst)
            except OSError: shutil.copy2(f, dst)
    shutil.copy2(src / "sequences" / SEQ / "calib.txt", seq / "calib.txt")
    shutil.copy2(src / "poses" / f"{SEQ}.txt", odo / "poses" / f"{SEQ}.txt")
    return frames, odometry_K(seq / "calib.txt"), odo


def pose_row(r: dict) -> dict:
    "The CSV's scores of an eval-pose result JSON (sequence 06)."
    s = r["sequences"][SEQ]
    mean = lambda d: None if not d or d.get("mean") is None else round(float(d["mean"]), 5)
    fp = s.get("five_point") or {}
    return dict(ate=mean(s["ate"]), re=mean(s["re"]), atde=mean(s["atde"]), fivepoint_atde=mean(fp.get("atde")),
                model_atde_fivepoint_pairs=mean(fp.get("model_atde")), t_err=s["drift"].get("t_err"),
                n_snippets=s["n_snippets"])


def run_start(name: str, out: Path, frames: Path, K, odo: Path, steps: int, recipe: dict, init: Path | None,
              seed: int = 0) -> dict:
    """Train the recipe for start `name` (from `init` where given) with `seed` and score it with eval-pose; its row
    (cached in OUT/<name>[-seed<seed>]/eval.json)."""
    d = out / (name if seed == 0 else f"{name}-seed{seed}")
    d.mkdir(parents=True, exist_ok=True)
    res_json, run = d / "eval.json", d / "run"
    if res_json.is_file(): return {"seed": seed, **json.loads(res_json.read_text())}
    with open(d / "log.txt", "a") as log:
        t0 = time.time()
        for args in of.recipe_commands(recipe, frames, K, run, steps, init):
            of._cli(args + (["--seed", str(seed)] if args[0] == "train" else []), log)
        minutes = round((time.time() - t0) / 60, 2)
        of._cli(["eval-pose", str(run), "--data", str(odo), "--sequences", SEQ, "--out-dir", str(d / "eval"),
                 "--no-progress", "--force"], log)
    ev = sorted((d / "eval").glob("pose_*.json"), key=lambda p: p.stat().st_mtime)[-1]
    cfg = json.loads((run / "config.json").read_text())
    row = dict(start=name, seed=cfg.get("seed", seed), init=of._shown(init), steps=cfg["steps"], minutes=minutes, **pose_row(json.loads(ev.read_text())))
    with atomic_path(res_json, suffix=".json") as tmp: Path(tmp).write_text(json.dumps(row, indent=1) + "\n")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--init", required=True, metavar="RUN", help="the prior: a run folder or checkpoint (width 0.25, 64x208)")
    ap.add_argument("--steps", type=int, default=1500, help="training steps (the README's CPU budget)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="train seeds (default: 0)")
    ap.add_argument("--source", default=None, help="a KITTI odometry root holding sequence 06 (default: the fixture)")
    ap.add_argument("--out", default="runs/prior-odometry")
    ap.add_argument("--results", default=None, help="also write results.csv and meta.json here (e.g. results/prior-odometry)")
    a = ap.parse_args(argv)
    init = Path(a.init).resolve()
    if not init.exists(): ap.error(f"--init {a.init}: no such run folder or checkpoint")
    if a.steps < 1: ap.error(f"--steps: expected an integer >= 1, got {a.steps}")
    import pandas as pd
    from epipolar_sfm.studies.provenance import write_meta
    out = Path(a.out); out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    try:
        frames, K, odo = make_footage(out, a.source)
        with open(out / "log.txt", "a") as log:                       # the five-point baseline, once
            if not list((odo / "sequences" / SEQ).glob("essential_*full*.npz")):
                of._cli(["prepare", str(odo), "--cache-at-full-resolution", "--no-progress"], log)
        recipe = of.readme_recipe()
        rows = [run_start(n, out, frames, K, odo, a.steps, recipe, i, seed) for seed in a.seeds
                for n, i in (("scratch", None), ("prior", init))]
    except (FileNotFoundError, RuntimeError, ValueError) as e:
        print(f"prior_odometry: {e}", file=sys.stderr)
        return 2
    df = pd.DataFrame(rows)[COLUMNS]
    print(df.to_string(index=False))
    folders = [out] + ([Path(a.results)] if a.results else [])
    for f in folders:
        f.mkdir(parents=True, exist_ok=True)
        with atomic_path(f / "results.csv", suffix=".csv") as tmp: df.to_csv(tmp, index=False)
    cmd = (f"python bench/prior_odometry.py --init {a.init} --out {a.out}" + (f" --results {a.results}" if a.results else "")
           + (" --seeds " + " ".join(map(str, a.seeds)) if a.seeds != [0] else ""))
    write_meta(folders, dict(kind="prior-odometry", preset=dict(size=[64, 208], steps=a.steps, width=0.25, lr=1e-3,
                                                               threads=1, parallel=1, init=a.init, sequence=SEQ,
                                                               seeds=a.seeds)), cmd,
               time.time() - t0, shlex.join([Path(sys.argv[0]).as_posix(), *(argv or sys.argv[1:])]),
               SimpleNamespace(threads=1, parallel=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
