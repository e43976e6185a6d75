"""The README's own-frames recipe, as written there, on footage it was not tuned on, at the CPU budget.

The first `sh` block of README.md's "Your own frames" section is read and run: its `prepare` and `train` commands with
the footage's folder and intrinsics in place of `my_frames` and `--K`, and the budget of a 2-core laptop in place of
the recipe's size and steps (`--size 64 208 --steps STEPS`, plus `--net width=0.25 --lr 1e-3 --workers 0`). Every
other flag is the README's. The trained run is then scored with `eval-depth` on held-out frames against their ground
truth, beside the constant depth (median scaled, the same protocol).

    python bench/own_footage.py --out runs/own-footage --results results/own-footage          # every footage
    python bench/own_footage.py --footage kitti360-stop --steps 1500 --out runs/own-footage    # one of them

Footage:
  kitti360-stop   35 real KITTI-360 frames of a town street (`shared/fixtures/kitti360_slice`, 3000-3034) with a stop
                  of 12 frames at 3017 (the frame repeated, a queue at a light); scored on 3035-3049 against the lidar
  kitti360-queue  the same real frames, stop and held-out frames with a car pasted at the same pixels of every frame
                  (a follower in the queue ahead: 1.8 x 1.4 m at 9 m on the road, its pixels cut from frame 3000's
                  parked car); its depth in the held-out frames' ground truth is the plane's 9 m where the lidar had a
                  point. `follower_depth` is the median of the predicted depth over the pasted car (median scaled
                  like the rest) over its true 9 m: a run that puts the follower at infinity reads far above 1
  synthetic-hard  the synthetic world with a stop and two cars that drive with the camera (120 frames, world 0);
                  scored on the held-out world (seed 1000, 40 frames) against its dense depth
  synthetic-plain the synthetic world without either (same sizes): nothing should be switched on

Writes `results.csv` (one row per footage: what `prepare` measured, the loss `train` chose, steps, minutes, Abs Rel and
the other measures, the constant's Abs Rel) and `meta.json` (date, commit, CPU, minutes) to --out and --results.
Runs one footage at a time with 1 torch thread; a finished footage (its eval JSON) is not trained again.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from epipolar_sfm.studies.provenance import write_meta        # noqa: E402
from epipolar_sfm.core import atomic_path, fixture    # noqa: E402

BUDGET = ["--net", "width=0.25", "--lr", "1e-3", "--workers", "0", "--no-progress"]


def readme_recipe(readme: Path = ROOT / "README.md") -> dict:
    "{'prepare': argv, 'train': argv} of the first sh block of the README's 'Your own frames' section (comments dropped)."
    text = readme.read_text()
    m = re.search(r"^## Your own frames\n(.*?)(?=^## )", text, re.S | re.M)
    if not m: raise ValueError(f"{readme}: no '## Your own frames' section")
    block = re.search(r"```sh\n(.*?)```", m.group(1), re.S)
    if not block: raise ValueError(f"{readme}: no sh block in 'Your own frames'")
    cmds = {}
    for line in block.group(1).splitlines():
        a = shlex.split(line, comments=True)
        if len(a) >= 2 and a[0] == "epipolar-sfm" and a[1] not in cmds: cmds[a[1]] = a[2:]
    for k in ("prepare", "train"):
        if k not in cmds: raise ValueError(f"{readme}: the own-frames recipe has no `epipolar-sfm {k}` line")
    return cmds


def _replace_opt(argv: list, name: str, values: list) -> list:
    "argv with option `name`'s values replaced by `values` (appended when absent)."
    out, i = [], 0
    while i < len(argv):
        if argv[i] == name:
            i += 1
            while i < len(argv) and not argv[i].startswith("--"): i += 1
            continue
        out.append(argv[i]); i += 1
    return out + [name, *values]


def recipe_commands(recipe: dict, frames: Path, K, run: Path, steps: int) -> list:
    "The prepare and train argv of the recipe for `frames` (intrinsics `K` = fx fy cx cy), at the CPU budget."
    prep = [str(frames)] + [a for a in recipe["prepare"][1:]]            # the recipe's DATA is its first argument
    prep = _replace_opt(prep, "--K", [f"{x:.6g}" for x in K])
    prep = _replace_opt(prep, "--size", ["64", "208"]) + ["--no-progress"]
    tr = _replace_opt(list(recipe["train"]), "--data", [str(frames)])
    tr = _replace_opt(tr, "--out", [str(run)])
    tr = _replace_opt(tr, "--size", ["64", "208"])
    tr = _replace_opt(tr, "--steps", [str(steps)]) + BUDGET
    return [["prepare", *prep], ["train", *tr]]


def _cli(args: list, log) -> None:
    cmd = [sys.executable, "-m", "epipolar_sfm.studies.cli", *args]
    print("$ epipolar-sfm " + shlex.join(args), file=log, flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    if r.returncode != 0: raise RuntimeError(f"epipolar-sfm {args[0]} failed (exit {r.returncode}); see {log.name}")


STOP_ORDER = list(range(18)) + [17] * 12 + list(range(18, 35))   # of frames 3000-3034: 3017 stands for 13 frames


def make_kitti360_stop(d: Path) -> tuple:
    "The KITTI-360 footage with a stop: (frames folder, K, eval-depth args)."
    src = fixture("kitti360_slice")
    if src is None: raise FileNotFoundError("shared/fixtures/kitti360_slice: not found (the kitti360-stop footage needs it)")
    frames = d / "frames"
    if not (frames / "K.txt").is_file():
        frames.mkdir(parents=True, exist_ok=True)
        train = [f for f in sorted((src / "frames").glob("*.png")) if 3000 <= int(f.stem) <= 3034]
        for i, j in enumerate(STOP_ORDER): shutil.copy(train[j], frames / f"{i:06d}.png")
        shutil.copy(src / "K.txt", frames / "K.txt")
    K = [float(x) for x in (src / "K.txt").read_text().split()[:4]]
    return frames, K, ["--data", str(src), "--frames", "3035-3049"]


QUEUE_CAR = dict(width_m=1.8, height_m=1.4, depth_m=9.0, camera_height_m=1.55, crop=(185, 270, 1095, 1230))


def queue_box(K) -> tuple:
    "(top, bottom, left, right) pixels of the pasted follower in a full-size KITTI-360 frame with intrinsics K (fx fy cx cy)."
    fx, fy, cx, cy = K
    c = QUEUE_CAR
    bottom = cy + fy * c["camera_height_m"] / c["depth_m"]                 # where the road plane is 9 m away
    h, w = fy * c["height_m"] / c["depth_m"], fx * c["width_m"] / c["depth_m"]
    return int(round(bottom - h)), int(round(bottom)), int(round(cx - w / 2)), int(round(cx + w / 2))


def _paste_follower(img, car, box):
    import cv2
    t, b, l, r = box
    out = img.copy()
    out[t:b, l:r] = cv2.resize(car, (r - l, b - t), interpolation=cv2.INTER_AREA)
    return out


def make_kitti360_queue(d: Path) -> tuple:
    "KITTI-360 with a stop and a follower pasted in every frame: (frames folder, K, eval-depth args on the pasted held-out frames)."
    import cv2
    src = fixture("kitti360_slice")
    if src is None: raise FileNotFoundError("shared/fixtures/kitti360_slice: not found (the kitti360-queue footage needs it)")
    K = [float(x) for x in (src / "K.txt").read_text().split()[:4]]
    box = queue_box(K)
    y0, y1, x0, x1 = QUEUE_CAR["crop"]
    car = cv2.imread(str(src / "frames" / "0000003000.png"))[y0:y1, x0:x1]
    frames, test = d / "frames", d / "test"
    if not (frames / "K.txt").is_file():
        frames.mkdir(parents=True, exist_ok=True)
        train = [f for f in sorted((src / "frames").glob("*.png")) if 3000 <= int(f.stem) <= 3034]
        for i, j in enumerate(STOP_ORDER):                                   # the same stop as kitti360-stop
            cv2.imwrite(str(frames / f"{i:06d}.png"), _paste_follower(cv2.imread(str(train[j])), car, box))
        shutil.copy(src / "K.txt", frames / "K.txt")
    if not (test / "K.txt").is_file():
        (test / "frames").mkdir(parents=True, exist_ok=True); (test / "depth").mkdir(parents=True, exist_ok=True)
        t, b, l, r = box
        for f in sorted((src / "frames").glob("*.png")):
            if not 3034 <= int(f.stem) <= 3049: continue                      # 3034: the first held-out frame's source
            cv2.imwrite(str(test / "frames" / f.name), _paste_follower(cv2.imread(str(f)), car, box))
            dep = cv2.imread(str(src / "depth" / f.name), cv2.IMREAD_UNCHANGED)
            patch = dep[t:b, l:r]
            patch[patch > 0] = int(round(QUEUE_CAR["depth_m"] * 256))          # the car hides what the lidar saw there
            cv2.imwrite(str(test / "depth" / f.name), dep)
        shutil.copy(src / "K.txt", test / "K.txt")
    return frames, K, ["--data", str(test), "--frames", "3035-3049"]


def follower_depth(run: Path, test: Path, K) -> float:
    """Median over the held-out frames of the predicted depth over the pasted follower, median scaled by the frame's
    ground truth (as eval-depth scales it), over its true depth: 1 is right; far above 1, the follower went to infinity."""
    import cv2
    import numpy as np
    from epipolar_sfm.depth_metrics import scale_and_clip
    from epipolar_sfm.kitti import read_image
    from epipolar_sfm.inference import load_checkpoint, predict_depth
    m = load_checkpoint(run)
    t, b, l, r = queue_box(K)
    out = []
    for n in range(3035, 3050):
        img, prev = read_image(test / "frames" / f"{n:010d}.png"), read_image(test / "frames" / f"{n - 1:010d}.png")
        pred = predict_depth(m, img, prev)
        gt = cv2.imread(str(test / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 256
        ok = (gt > 1e-3) & (gt < 80)
        _, ratio = scale_and_clip(gt[ok], pred[ok])                            # eval-depth's median scaling
        out.append(np.median(pred[t:b, l:r]) * ratio / QUEUE_CAR["depth_m"])
    return float(np.median(out))


def make_synthetic(d: Path, hard: bool) -> tuple:
    "A synthetic world as a folder of frames: (frames folder, K, eval-depth args on the held-out world)."
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.synthetic import make_synthetic_dataset
    kw = dict(speed_profile="stop", follow=True) if hard else {}
    make_synthetic_dataset(d / "world", n_sequences=1, n_frames=120, size=(64, 208), seed=0, progress=False, **kw)
    make_synthetic_dataset(d / "test", n_sequences=1, n_frames=40, size=(64, 208), seed=1000, progress=False, **kw)
    seq = KittiOdometry(d / "world").sequences[0]
    frames = d / "frames"
    if not frames.is_dir():
        frames.mkdir(parents=True)
        for f in seq.frames: shutil.copy(f, frames / Path(f).name)
    K = [seq.K[0, 0], seq.K[1, 1], seq.K[0, 2], seq.K[1, 2]]
    return frames, K, ["--data", str(d / "test")]


FOOTAGE = {"kitti360-stop": make_kitti360_stop,
           "kitti360-queue": make_kitti360_queue,
           "synthetic-hard": lambda d: make_synthetic(d, True),
           "synthetic-plain": lambda d: make_synthetic(d, False)}


def run_footage(name: str, out: Path, steps: int, recipe: dict) -> dict:
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    frames, K, eval_args = FOOTAGE[name](d)
    run = d / "run"
    res_json = d / "eval.json"
    if res_json.is_file(): return json.loads(res_json.read_text())
    t0 = time.time()
    with open(d / "log.txt", "a") as log:
        for args in recipe_commands(recipe, frames, K, run, steps): _cli(args, log)
        train_s = time.time() - t0
        _cli(["eval-depth", str(run), *eval_args, "--out-dir", str(d / "eval"), "--no-progress", "--force"], log)
    ev = sorted((d / "eval").glob("*.json"), key=lambda p: p.stat().st_mtime)[-1]
    r = json.loads(ev.read_text())
    motion = json.loads(next(frames.glob("motion_*.json")).read_text())
    cfg = json.loads((run / "config.json").read_text())
    fo = motion.get("footage") or {}
    row = dict(footage=name, frames=len(list(frames.glob("*.png"))), followers=fo.get("followers"), moving=fo.get("moving"),
               loss=json.dumps(cfg["loss"], sort_keys=True), steps=cfg["steps"], minutes=round(train_s / 60, 2),
               **{f"depth_{k}": v for k, v in r["model"].items()}, const_abs_rel=r["constant"]["abs_rel"],
               n_images=r["n_images"])
    if name == "kitti360-queue": row["follower_depth"] = round(follower_depth(run, d / "test", K), 3)
    with atomic_path(res_json, suffix=".json") as tmp: Path(tmp).write_text(json.dumps(row, indent=1) + "\n")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--footage", nargs="+", default=list(FOOTAGE), choices=list(FOOTAGE))
    ap.add_argument("--steps", type=int, default=1500, help="training steps (the CPU budget: 1500 at 208x64, width 0.25)")
    ap.add_argument("--out", default="runs/own-footage")
    ap.add_argument("--results", default=None, help="also write results.csv and meta.json here (e.g. results/own-footage)")
    a = ap.parse_args(argv)
    import pandas as pd
    out = Path(a.out); out.mkdir(parents=True, exist_ok=True)
    recipe = readme_recipe()
    t0, rows, cached_s = time.time(), [], 0.0
    for name in a.footage:
        done = (out / name / "eval.json").is_file()
        try: rows.append(run_footage(name, out, a.steps, recipe))
        except (FileNotFoundError, RuntimeError) as e: print(f"{name}: {e}", file=sys.stderr); continue
        if done: cached_s += 60 * float(rows[-1]["minutes"])    # trained by an earlier invocation: its training time
    if not rows: return 1
    df = pd.DataFrame(rows)
    cols = ["footage", "followers", "moving", "loss", "steps", "minutes", "depth_abs_rel", "depth_rmse", "depth_a1", "const_abs_rel"]
    print(df[cols].to_string(index=False))
    folders = [out] + ([Path(a.results)] if a.results else [])
    for f in folders:
        f.mkdir(parents=True, exist_ok=True)
        old = f / "results.csv"
        d = df
        if old.is_file():                                              # other footage measured earlier stays
            prev = pd.read_csv(old)
            d = pd.concat([prev[~prev.footage.isin(df.footage)], df], ignore_index=True)
        with atomic_path(old, suffix=".csv") as tmp: d.to_csv(tmp, index=False)
    cmd = "python bench/own_footage.py --out runs/own-footage" + (f" --results {a.results}" if a.results else "")
    write_meta(folders, dict(kind="own-footage", preset=dict(size=[64, 208], steps=a.steps, width=0.25, lr=1e-3, threads=1, parallel=1)), cmd,
               time.time() - t0 + cached_s, shlex.join([Path(sys.argv[0]).as_posix(), *(argv or sys.argv[1:])]),
               SimpleNamespace(threads=1, parallel=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
