"""What geometry alone gives: `moving.geometry_scores` (five-point pose + DIS flow, triangulated per pixel, no
learning) on the held-out frames of a committed study, scored with the study's own protocol beside its constant
depth, into `results/STUDY/geometry.json`.

    python bench/geometry_baseline.py --results results/demo
    python bench/geometry_baseline.py --all                    # every study in STUDIES
    python bench/geometry_baseline.py --results results/demo --choices    # also the fill and threshold choices

The study's `meta.json` rebuilds its preset (`ablation.preset_from_meta`): a synthetic study's held-out world (world
seed + 1000, `make_synthetic_dataset` with the arguments `ablation.make_benchmark` gives it) is rendered again under
`--work`; a real-frames study is scored on its frame folder's `test_range` against the lidar. The constant depth's
Abs Rel on the same frames must be the study's own (results.csv's `const_abs_rel`, the demo's depth_table.csv row):
the script says so, records both, and exits 1 when they differ.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

STUDIES = ("results/demo", "results/synthetic-cpu", "results/synthetic-cpu-claims", "results/synthetic-cpu-long",
           "results/synthetic-cpu-hard", "results/kitti360-cpu")
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
SETTINGS = dict(upsample=2, min_parallax=0.5, tau_s=2.0, fb_max=1.0, fill="smooth")   # triangulated_depth's defaults
VARIANTS = {"upsample 1": dict(upsample=1)}                                          # in every geometry.json
CHOICES = {"fill median": dict(fill="median"), "min_parallax 1.0": dict(min_parallax=1.0),
           "min_parallax 0.25": dict(min_parallax=0.25)}                            # with --choices
MATCH_TOL = 1e-4       # the constant's Abs Rel here and in the study's table (4 decimals in the demo's CSV)


def study_data(folder: Path, work: Path) -> dict:
    """Where a study's held-out frames are: dict(data, frames, size, what, world_seed) from its meta.json, rendering a
    synthetic held-out world under `work` when it is not there yet."""
    from epipolar_sfm.studies.ablation import preset_from_meta, real_source
    meta_path = folder / "meta.json"
    if not meta_path.is_file(): raise FileNotFoundError(f"{meta_path}: a study's results folder has one")
    meta = json.loads(meta_path.read_text())
    p = preset_from_meta(meta.get("preset") or {})
    if p.frames is not None:
        src = real_source(p)
        lo, hi = p.test_range
        return dict(data=src, frames=f"{lo}-{hi}", size=tuple(p.size), world_seed=None,
                    what=f"{p.frames}: frames {lo}-{hi} against their lidar, at {p.size[1]}x{p.size[0]}")
    from epipolar_sfm.synthetic import make_synthetic_dataset
    ws = int(meta.get("world_seed", meta.get("seed", 0)))
    root = work / f"world-{ws}{p.world_tag}-test-{p.test_sequences}x{p.test_frames}-{p.size[1]}x{p.size[0]}"
    make_synthetic_dataset(root, n_sequences=p.test_sequences, n_frames=p.test_frames, size=tuple(p.size), seed=ws + 1000,
                           progress=False, **dict(p.world))
    hard = f" with {', '.join(f'{k}={v}' for k, v in p.world)}" if p.world else ""
    return dict(data=root, frames=None, size=tuple(p.size), world_seed=ws,
                what=f"synthetic world {ws}{hard}: the held-out world (seed {ws + 1000}, {p.test_sequences}x{p.test_frames} "
                     f"frames, {p.size[1]}x{p.size[0]})")


def study_constant(folder: Path) -> float | None:
    "The constant depth's Abs Rel in the study's own table: results.csv's `const_abs_rel`, or the demo's depth_table.csv."
    import pandas as pd
    if (folder / "results.csv").is_file():
        c = pd.read_csv(folder / "results.csv")["const_abs_rel"].dropna()
        return float(c.mean()) if len(c) else None
    if (folder / "depth_table.csv").is_file():
        t = pd.read_csv(folder / "depth_table.csv")
        c = t[t.method == "constant depth"].abs_rel
        return float(c.iloc[0]) if len(c) else None
    return None


def score(folder: Path, work: Path, choices: bool = False, command: str | None = None) -> dict:
    "Score one study and write its geometry.json; returns what it wrote."
    from epipolar_sfm.studies.provenance import machine_info
    from epipolar_sfm.core import atomic_write_text
    from epipolar_sfm.moving import GEOMETRY_JSON, GEOMETRY_ROW, geometry_scores
    t0 = time.time()
    d = study_data(folder, work)
    run = lambda **kw: geometry_scores(d["data"], frames=d["frames"], size=d["size"], **{**SETTINGS, **kw})
    r = run()
    sub = lambda name: ((r.get("subsets") or {}).get(name) or {}).get("model", {}).get("abs_rel")
    const, theirs = float(r["constant"]["abs_rel"]), study_constant(folder)
    variants = {name: {k: r2["model"][k] for k in METRICS} for name, kw in
                {**VARIANTS, **(CHOICES if choices else {})}.items() for r2 in [run(**kw)]}
    m = machine_info()
    out = dict(study=folder.as_posix(), row=GEOMETRY_ROW, data=d["what"], frames=d["frames"], size=list(d["size"]),
               settings=SETTINGS, metrics={k: r["model"][k] for k in METRICS}, moving_abs_rel=sub("moving"),
               low_texture_abs_rel=sub("low_texture"), constant_abs_rel=const, study_constant_abs_rel=theirs,
               constant_matches=None if theirs is None else bool(abs(const - theirs) <= MATCH_TOL),
               n_images=int(r["n_images"]), valid=r["geometry"]["valid"], n_pairs=r["geometry"]["n_pairs"],
               no_pose=r["geometry"]["no_pose"], variants=variants,
               per_image=[dict(name=x.get("name"), abs_rel=round(float(x["abs_rel"]), 4), valid=round(float(x["valid"]), 3),
                               no_pose=int(x["no_pose"])) for x in r.get("per_image", []) if "valid" in x],
               command=command or f"python bench/geometry_baseline.py --results {folder.as_posix()}",
               date=datetime.now(timezone.utc).isoformat(timespec="seconds"), commit=m["commit"], cpu=m["cpu"],
               cores=m["cores"], seconds=round(time.time() - t0, 1))
    atomic_write_text(folder / GEOMETRY_JSON, json.dumps(out, indent=1) + "\n")
    return out


def line(g: dict) -> str:
    "One line of what a geometry.json says."
    v = " ".join(f"{k}: {x['abs_rel']:.3f}" for k, x in g["variants"].items())
    mv = "" if g["moving_abs_rel"] is None else f", moving {g['moving_abs_rel']:.3f}"
    same = {True: "matches the study's", False: "DIFFERS from the study's", None: "no study table to compare"}[g["constant_matches"]]
    theirs = "" if g["study_constant_abs_rel"] is None else f" {g['study_constant_abs_rel']:.4f}"
    return (f"{g['study']}: geometry Abs Rel {g['metrics']['abs_rel']:.3f} (δ<1.25 {g['metrics']['a1']:.3f}{mv}; "
            f"{100 * g['valid']:.0f}% of pixels triangulated; {v}) vs constant {g['constant_abs_rel']:.4f} ({same}{theirs}); "
            f"{g['n_images']} images, {g['seconds']:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", nargs="+", default=None, help="study results folders (with meta.json), e.g. results/demo")
    ap.add_argument("--all", action="store_true", help=f"every committed study: {', '.join(STUDIES)}")
    ap.add_argument("--choices", action="store_true", help=f"also score the choices {', '.join(CHOICES)} (variants in the JSON)")
    ap.add_argument("--work", default="runs/geometry", help="where the synthetic held-out worlds are rendered (default: %(default)s)")
    a = ap.parse_args(argv)
    if not a.all and not a.results: ap.error("give --results FOLDER ... or --all")
    folders = [Path(f) for f in (STUDIES if a.all else a.results)]
    for f in folders:
        if not (f / "meta.json").is_file(): ap.error(f"--results: {f / 'meta.json'}: not a study's results folder")
    cmd = "python bench/geometry_baseline.py " + ("--all" if a.all else "--results " + " ".join(f.as_posix() for f in folders)) \
          + (" --choices" if a.choices else "")
    bad = 0
    for f in folders:
        g = score(f, Path(a.work), a.choices, cmd)
        print(line(g), flush=True)
        bad += g["constant_matches"] is False
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
