"""Metric depth from the camera's height, scored against ground truth (see nbs/23_metric.ipynb and the scalings of
nbs/30_eval_depth.ipynb): every run is evaluated on the held-out frames with median scaling, no scaling, and
camera-height scaling (per frame, and the sequence-median variant) with the road plane's normal kept near each of:
the down axis (within 20 degrees), the road normal measured for the mount (within --max-tilt), and the road normal
that the direction of travel gives (metric.travel_axis of the run's pose net on the scored frames: within
metric.TRAVEL_MAX_TILT_DEG, and within each of --travel-sweep's cones). The rows are merged into OUT/results.csv (one
row per data, run, scaling, normal, cone, variant; column `normal`), rendered by `metric_table` into
OUT/metric_table.md (`python bench/metric_scale.py --out OUT --table` renders it again from results.csv), and the
invocation is added to OUT/meta.json.

    # KITTI-360 slice: the mount measured on the training frames' lidar, scored on the held-out frames
    python bench/metric_scale.py --out results/kitti360-metric --data ../shared/fixtures/kitti360_slice \\
        --frames 3035-3049 --measure-frames 3000-3034 \\
        --run trained=runs/kitti360-metric/runs/final_warm-up-s0 --run refined=runs/kitti360-metric/runs/final_warm-up-s0-refined200 \\
        --profile
    # the synthetic world's test sequence: the camera height is the world's (SyntheticStreet(1000, 0).cam_h), its
    # camera level (pitch and roll of a fraction of a degree): the road's normal is the down axis
    python bench/metric_scale.py --out results/kitti360-metric --data runs/synthetic-metric/data/world-0-test \\
        --camera-height-of-world 1000 0 --ground-normal 0 1 0 --run synthetic=runs/synthetic-metric/runs/final_warm-up-s0

Both at one torch thread (the bench sets it), one process.

The runs come from `epipolar-sfm ablation --preset kitti360-cpu --only "final warm-up" --seeds 0 --out
runs/kitti360-metric` and `epipolar-sfm ablation --preset synthetic-cpu --only "final warm-up" --seeds 0 --out
runs/synthetic-metric` (one torch thread each). Evaluations are cached in each run's eval/ folder.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from epipolar_sfm.studies.ablation import PRESETS
from epipolar_sfm.studies.provenance import write_meta
from epipolar_sfm.core import atomic_write_text
from epipolar_sfm.data import FrameFolder, read_gt_depth
from epipolar_sfm.eval_depth import METRICS, _frame_spec, evaluate_depth, select_frames
from epipolar_sfm.metric import TRAVEL_MAX_TILT_DEG, measure_camera_mount

COMMAND = ("python bench/metric_scale.py --out results/kitti360-metric --data ../shared/fixtures/kitti360_slice --frames 3035-3049 "
           "--measure-frames 3000-3034 --run trained=runs/kitti360-metric/runs/final_warm-up-s0 "
           "--run refined=runs/kitti360-metric/runs/final_warm-up-s0-refined200 --profile; "
           "python bench/metric_scale.py --out results/kitti360-metric --data runs/synthetic-metric/data/world-0-test "
           "--camera-height-of-world 1000 0 --ground-normal 0 1 0 --run synthetic=runs/synthetic-metric/runs/final_warm-up-s0 "
           "(one torch thread; after epipolar-sfm ablation --preset kitti360-cpu --only 'final warm-up' --seeds 0 --out runs/kitti360-metric and "
           "epipolar-sfm ablation --preset synthetic-cpu --only 'final warm-up' --seeds 0 --out runs/synthetic-metric)")

COLUMNS = ["data", "run", "checkpoint", "scaling", "normal", "variant", "camera_height", "ground_normal", "max_tilt_deg",
           "normal_source", "normal_off_reference_deg", *METRICS, "abs_rel_over_median", "scale_error_median_abs", "scale_error_median", "frames_within_10", "n_frames",
           "n_fit_failed", "key"]


def mount_of(data: Path, frames: str) -> dict:
    "The camera's height and road normal measured on the lidar of `frames` of a frame folder (metric.measure_camera_mount)."
    seq = FrameFolder(data).sequences[0]
    picked = select_frames([seq], frames)
    return measure_camera_mount([read_gt_depth(s.depth[i], s.depth_scale) for s, i in picked], seq.K) | {"frames": frames}


def road_profile(run: str, data: Path, frames, mount: dict, bands=np.linspace(0.5, 1.0, 11)) -> dict:
    """Where a net's road goes wrong: on the lidar's road pixels of the scored frames (within 2% of the road plane fitted
    to each frame's lidar), the median of pred * r / lidar per band of image rows (r = the frame's median ratio), and
    the tilt of the plane fitted to the prediction with the normal free (20 degrees) and the truth's."""
    import torch
    from epipolar_sfm.eval_depth import load_model, predict_depth_batch
    from epipolar_sfm.depth_metrics import resize_depth
    from epipolar_sfm.inference import source_indices
    from epipolar_sfm.geometry import resize_intrinsics
    from epipolar_sfm.kitti import read_frames
    from epipolar_sfm.metric import backproject, camera_height_scale
    from epipolar_sfm.depth_metrics import scale_depth
    model = load_model(run)
    seq = FrameFolder(data).sequences[0]
    prof, tilts = [], []
    with torch.no_grad():
        for s, i in select_frames([seq], frames):
            ims = read_frames([s.frames[i]] + [s.frames[j] for j in source_indices(i, len(s), model.n_views)])
            pred = predict_depth_batch(model, [ims[0]], [ims[1:]])[0]
            g = read_gt_depth(s.depth[i], s.depth_scale); v = g > 0
            pr = resize_depth(pred, g.shape); r = scale_depth(g, pred, max_depth=None, clip=False).ratio   # per-image median
            lf = camera_height_scale(g, s.K, 1.0, valid=v)
            road = v & (np.abs(backproject(g, s.K) @ lf["normal"] - lf["height"]) <= 0.02 * lf["height"])
            H = g.shape[0]
            row = []
            for a, b in zip(bands[:-1], bands[1:]):
                sel = road.copy(); sel[:int(a * H)] = False; sel[int(b * H):] = False
                row.append(np.median(pr[sel] * r / g[sel]) if sel.sum() > 50 else np.nan)
            prof.append(row)
            fit = camera_height_scale(pred, resize_intrinsics(s.K, ims[0].shape[:2], pred.shape), 1.0)
            tilts.append((fit["tilt_deg"], lf["tilt_deg"]))
    return dict(bands=bands, ratio=np.nanmedian(np.array(prof), 0), tilts=np.array(tilts))


def rows_of(name: str, run: str, data: Path, frames, h: float, normal, max_tilt: float, normal_label: str,
            sweep=(0.5, 2.0, 3.0)) -> list:
    """The CSV rows of one run: median, none, camera-height (per frame, sequence median) with the normal near the down
    axis (20 degrees), near `normal` (the mount's, `max_tilt`; column normal `normal_label`) and near the travel axis
    of the run's pose net (metric.TRAVEL_MAX_TILT_DEG, and each cone of `sweep`)."""
    kw = dict(frames=frames, extra_caps=(), keep_per_image=True)
    out, med = [], None
    variants = [("median", None, None, None), ("none", None, None, None), ("camera-height", "down axis", "down", None)]
    if normal is not None:
        variants.append(("camera-height", normal_label, tuple(float(x) for x in normal), float(max_tilt)))
    variants += [("camera-height", "travel axis", "travel", None)]
    variants += [("camera-height", "travel axis", "travel", float(t)) for t in sweep if t != TRAVEL_MAX_TILT_DEG]
    for scaling, label, gn, tilt in variants:
        height_kw = {"camera_height": h, "ground_normal": gn, "metric_fit": None if tilt is None else {"max_tilt_deg": tilt}}
        r = evaluate_depth(run, data, scaling=scaling, **kw, **(height_kw if scaling == "camera-height" else {}))
        if scaling == "median": med = r["model"]["abs_rel"]
        g = next(iter((r.get("camera_height") or {}).get("ground", {}).values()), None)
        off = (float(np.degrees(np.arccos(min(1.0, abs(np.dot(g["axis"], normal) / np.linalg.norm(normal))))))
               if g is not None and normal is not None else None)
        base = dict(data=str(data), run=name, checkpoint=r["checkpoint"]["sha"], scaling=scaling, key=r["key"], normal=label,
                    camera_height=h if scaling == "camera-height" else None,
                    ground_normal=" ".join(f"{x:.4f}" for x in g["axis"]) if g else None,
                    max_tilt_deg=g["max_tilt_deg"] if g else None, normal_source=g["source"] if g else None,
                    normal_off_reference_deg=off)
        def row(variant, model, err, n_failed=None):
            return {**base, "variant": variant, **{k: model[k] for k in METRICS}, "abs_rel_over_median": model["abs_rel"] / med,
                    "scale_error_median_abs": err["median_abs"] if err else None, "scale_error_median": err["median"] if err else None,
                    "frames_within_10": err["n_within_10"] if err else None, "n_frames": r["n_images"], "n_fit_failed": n_failed}
        ch = r.get("camera_height")
        out.append(row("per frame", r["model"], r.get("scale_error"), ch["n_fit_failed"] if ch else None))
        if ch: out.append(row("sequence median", ch["sequence_median"]["model"], ch["sequence_median"]["scale_error"], ch["n_fit_failed"]))
    return out


def _num(v):
    try: return float(v)
    except (TypeError, ValueError): return None

def metric_table(rows) -> str:
    """A Markdown table of results.csv's rows (dicts, as csv.DictReader gives them): per run and scaling, the normal the
    road plane was kept near (and its cone), Abs Rel, Abs Rel over the same run's median-scaled one, and the frames
    whose scale is within 10% of the ground truth's median ratio."""
    lines = ["| run | scaling | normal | Abs Rel | × median-scaled | frames within 10% |", "|---|---|---|---|---|---|"]
    for r in rows:
        sc = {"median": "median (ground truth)", "none": "none"}.get(r["scaling"], f"camera height, {r['variant']}")
        tilt = _num(r.get("max_tilt_deg"))
        normal = f"{r.get('normal') or 'down axis'}, within {tilt:g}°" if tilt is not None else ""
        off = _num(r.get("normal_off_reference_deg"))
        if r.get("normal") == "travel axis" and off is not None: normal += f" ({off:.2f}° from the reference)"
        within = f"{int(float(r['frames_within_10']))} of {r['n_frames']}" if r.get("frames_within_10") not in (None, "") else ""
        lines.append(f"| {r['run']} | {sc} | {normal} | {float(r['abs_rel']):.3f} | {float(r['abs_rel_over_median']):.2f} | {within} |")
    return "\n".join(lines) + "\n"

def write_table(out: Path) -> Path:
    "OUT/metric_table.md from OUT/results.csv (`metric_table`)."
    with open(out / "results.csv", newline="") as f: rows = list(csv.DictReader(f))
    text = ("Camera-height scaling on held-out frames (`bench/metric_scale.py`, `metric_table`): Abs Rel of the depth in "
            "metres (no median scaling) against the same run's median-scaled Abs Rel, and the frames whose scale is "
            "within 10% of the ground truth's median ratio. Reference normal: the road normal measured on the training "
            "frames' lidar (KITTI-360), the down axis (synthetic, level camera).\n\n" + metric_table(rows))
    atomic_write_text(out / "metric_table.md", text)
    return out / "metric_table.md"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="results folder (results.csv, meta.json, metric_table.md)")
    ap.add_argument("--table", action="store_true", help="only render OUT/metric_table.md from OUT/results.csv")
    ap.add_argument("--data", type=Path, help="frame folder or odometry-layout root with ground-truth depth")
    ap.add_argument("--frames", default=None, help="the frames scored (default: all)")
    ap.add_argument("--run", action="append", metavar="NAME=RUN", help="a run folder, named")
    ap.add_argument("--travel-sweep", type=float, nargs="*", default=[0.5, 2.0, 3.0], metavar="DEG",
                    help="further cones around the travel axis to score (default 0.5 2 3)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--measure-frames", help="measure the camera's height and road normal on the lidar of these frames")
    g.add_argument("--camera-height", type=float, help="the camera's height in metres")
    g.add_argument("--camera-height-of-world", type=int, nargs=2, metavar=("SEED", "SEQUENCE"),
                   help="the synthetic world's camera height of that sequence (SyntheticStreet(SEED, SEQUENCE).cam_h)")
    ap.add_argument("--ground-normal", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                    help="the road's normal of the mount, when not measured (--measure-frames measures it)")
    ap.add_argument("--max-tilt", type=float, default=2.0, help="cone around the measured normal, degrees (default 2)")
    ap.add_argument("--profile", action="store_true", help="also print where each net's road goes wrong (road_profile; "
                    "a frame folder with lidar)")
    a = ap.parse_args(argv)
    if a.table:
        print(f"wrote {write_table(Path(a.out))}")
        return 0
    if a.data is None or not a.run or not (a.measure_frames or a.camera_height or a.camera_height_of_world):
        ap.error("--data, --run and one of --measure-frames, --camera-height, --camera-height-of-world are needed (or --table)")
    import torch
    torch.set_num_threads(1)
    t0 = time.time()
    normal, mount = None, None
    if a.measure_frames:
        mount = mount_of(a.data, a.measure_frames)
        h, normal = mount["height"], mount["normal"]
        print(f"mount from the lidar of frames {a.measure_frames}: height {h:.4f} m (std {mount['height_std']:.4f}, "
              f"{mount['height_min']:.3f}-{mount['height_max']:.3f}), normal {np.round(normal, 4).tolist()} "
              f"({mount['tilt_deg']:.2f} deg off the down axis)")
    elif a.camera_height_of_world:
        from epipolar_sfm.street import SyntheticStreet
        h = float(SyntheticStreet(seed=a.camera_height_of_world[0], sequence=a.camera_height_of_world[1], n_frames=1).cam_h)
        print(f"synthetic world {a.camera_height_of_world}: camera height {h:.4f} m")
    else:
        h = a.camera_height
    if a.ground_normal is not None:
        if normal is not None: ap.error("--ground-normal: --measure-frames measures the normal")
        normal = np.asarray(a.ground_normal, dtype=np.float64) / np.linalg.norm(a.ground_normal)
    frames = [a.frames] if a.frames else None
    if frames: _frame_spec(frames)
    rows = []
    for spec in a.run:
        name, _, run = spec.partition("=")
        if not run: ap.error(f"--run: expected NAME=RUN, got {spec!r}")
        rows += rows_of(name, run, a.data, frames, h, normal, a.max_tilt, "measured (lidar)" if a.measure_frames else "given",
                        a.travel_sweep)
    if a.profile:
        for spec in a.run:
            name, _, run = spec.partition("=")
            pf = road_profile(run, a.data, frames, mount)
            print(f"{name}: pred * r / lidar on the road, median over the frames, by image rows (fractions of H):")
            print("  " + "  ".join(f"{x:.2f}-{y:.2f} {q:.3f}" for x, y, q in zip(pf["bands"][:-1], pf["bands"][1:], pf["ratio"])))
            t = pf["tilts"]
            print(f"  tilt of the plane fitted to the prediction (normal within 20 deg of the down axis): {t[:, 0].min():.1f}-"
                  f"{t[:, 0].max():.1f} deg (median {np.median(t[:, 0]):.1f}); the lidar's: {t[:, 1].min():.1f}-{t[:, 1].max():.1f}")
    out = Path(a.out)
    path = out / "results.csv"
    keep = []
    if path.is_file():
        with open(path, newline="") as f:
            keep = [r for r in csv.DictReader(f) if (r["data"], r["run"]) not in {(x["data"], x["run"]) for x in rows}]
        for r in keep:                                     # rows of other runs written without the column: their normal
            if not r.get("normal") and r["scaling"] == "camera-height":
                r["normal"] = "down axis" if r["ground_normal"] == "0.0000 1.0000 0.0000" and r["max_tilt_deg"] == "20" else "given"
    buf = io.StringIO()
    w = csv.DictWriter(buf, COLUMNS)
    w.writeheader()
    fmt = lambda v: f"{v:.6g}" if isinstance(v, float) else ("" if v is None else v)
    for r in keep + rows: w.writerow({k: fmt(r.get(k)) for k in COLUMNS})
    atomic_write_text(path, buf.getvalue())
    table = write_table(out)
    for r in rows:
        print(f"{r['run']:>9} {r['scaling']:>13} {r['variant']:>15} {r['normal'] or '':>16} {r['ground_normal'] or '-':>22} within {r['max_tilt_deg'] or '-':>4} deg: Abs Rel {r['abs_rel']:.4f} "
              f"({r['abs_rel_over_median']:.3f}x median)" + (f", scale within 10% on {r['frames_within_10']} of {r['n_frames']}, "
              f"median |error| {100 * r['scale_error_median_abs']:.1f}%" if r["frames_within_10"] is not None else ""))
    base = {"what": "metric depth from the camera's height: scalings scored against ground truth (bench/metric_scale.py)",
            "mount": None if mount is None else {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in mount.items()},
            "kind": "metric",
            "preset": dict(threads=1, parallel=1, presets="kitti360-cpu / synthetic-cpu", entry="final warm-up", seeds=[0],
                           runs="trained at the presets' threads and parallel runs; this bench scores them, one process, one thread")}
    old = {}
    if (out / "meta.json").is_file():
        import json
        old = json.loads((out / "meta.json").read_text())
    base = {**{k: v for k, v in old.items() if k not in ("command", "invocations", "minutes")}, **{k: v for k, v in base.items() if v is not None}}
    write_meta([out], base, COMMAND, time.time() - t0, "python bench/metric_scale.py " + shlex.join(sys.argv[1:] if argv is None else argv),
               dataclasses.replace(PRESETS["kitti360-cpu"], threads=1, parallel=1))
    print(f"wrote {path}, {table} and {out / 'meta.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
