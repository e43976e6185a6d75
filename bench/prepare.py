"""Pairs per second of the five-point cache that `epipolar-sfm prepare` builds, on real KITTI frames, and where the
time of one pair goes.

    python bench/prepare.py [--workers 1 2] [--paths per-pair per-chunk per-frame per-chunk-gb per-frame-gb] [--copies 4] [--repeat 1]
    python bench/prepare.py --profile-only

Data: the real KITTI odometry slice (shared/fixtures/kitti_odometry, sequence 06, 51 frames of 1226x370) taken as
`--copies` sequences of an odometry tree, each built by `prepare.build_cache` with prepare's defaults: E estimated at
most 832 pixels wide (`prepare.fivepoint_size`: 832x251), the pairs of the snippets that training at 416x128 takes
(`prepare.snippet_plan`, motion measured first, outside the timing), symmetric pairs estimated once.

Paths, all through `essential_cache.build_essential_cache` with the same estimator (their caches are checked equal):
  * per-pair:  `per_frame=False, chunk_size=1`: every pair detects SIFT on both of its frames;
  * per-chunk: `per_frame=False`: each chunk of neighbouring pairs detects its frames (a frame on a border twice);
  * per-frame: the default: every frame detected once, matched for each of its pairs;
  * per-chunk-gb, per-frame-gb: per-chunk and per-frame with workers that give freed memory back to the system
    (glibc's default), where the workers keep it by default (`cache_executor.keep_freed_memory`).

Columns: wall seconds and pairs/s of the whole build (pools, reading, writing the cache), the SIFT detections it
ran, `cpu s` (CPU seconds of the work, summed over the worker processes) and `pairs/cpu-s x2` (pairs per CPU second
times two: the rate of two cores that do nothing else). The profile times each stage of one pair in this process,
one thread, over the pairs of one sequence. The machine is shared: compare the rows of one run, not across runs; the
load average printed with each row says how busy the machine is.
"""
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):    # one BLAS thread, as in the workers
    os.environ.setdefault(_v, "1")

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from epipolar_sfm import cache_executor  # noqa: E402
from epipolar_sfm import fivepoint as fp  # noqa: E402
from epipolar_sfm.essential_cache import build_essential_cache  # noqa: E402
from epipolar_sfm.geometry import check_intrinsics  # noqa: E402
from epipolar_sfm.core import fixture  # noqa: E402
from epipolar_sfm.data import KittiOdometry, snippet_offsets  # noqa: E402
from epipolar_sfm.motion_plan import sequence_motion  # noqa: E402
from epipolar_sfm.prepare import build_cache, fivepoint_size, snippet_plan  # noqa: E402
from epipolar_sfm.kitti import read_frame  # noqa: E402

TRAIN_SIZE = (128, 416)
PATHS = {"per-pair": dict(per_frame=False, chunk_size=1), "per-chunk": dict(per_frame=False), "per-frame": {},
         "per-chunk-gb": dict(per_frame=False), "per-frame-gb": {}}
# "-gb": workers that give freed memory back to the system (glibc's default) instead of keeping it
ARRAYS = ("ok", "inliers", "n_matches")


def make_tree(root: Path, copies: int) -> Path:
    "An odometry tree of `copies` sequences, each the fixture's sequence 06 (frames linked, calib.txt copied)."
    src = fixture("kitti_odometry", "sequences", "06")
    if src is None: sys.exit("fixture not found: shared/fixtures/kitti_odometry")
    for k in range(copies):
        d = root / "sequences" / f"{k:02d}"
        (d / "image_0").mkdir(parents=True)
        shutil.copy(src / "calib.txt", d / "calib.txt")
        for f in sorted((src / "image_0").glob("*.png")): (d / "image_0" / f.name).symlink_to(f.resolve())
    return root


def plan_pairs(seq) -> list:
    "The pairs `prepare.build_cache` asks for (snippets of 3 frames at the training size)."
    items, _ = snippet_plan(seq, 3, TRAIN_SIZE)
    return sorted({(t, t + o * k) for t, k in items for o in snippet_offsets(3)})


def _init_giving_memory_back():
    "The workers' initializer without `cache_executor.keep_freed_memory`."
    import torch
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _pool_context_giving_memory_back(mp_context):
    ctx, fns, _ = _pool_context(mp_context)
    return ctx, fns, _init_giving_memory_back


_pool_context = cache_executor.pool_context                # where `run_chunks` looks it up


def load() -> str: return "load " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def build_all(seqs, workers: int, kw: dict):
    "Build every sequence's cache as `prepare` does; (seconds, pairs, detections, cpu seconds, caches)."
    for s in seqs:
        for p in s.root.glob("essential_*"): shutil.rmtree(p) if p.is_dir() else p.unlink()
    t0, n, det, cpu, caches = time.perf_counter(), 0, 0, 0.0, []
    for s in seqs:
        c = build_cache(s, size=fivepoint_size(s.size), train_size=TRAIN_SIZE, workers=workers, progress=False, **kw)
        n += len(c.pairs); det += c.stats["frames_detected"]; cpu += c.stats["cpu_seconds"]; caches.append(c)
    return time.perf_counter() - t0, n, det, cpu, caches


def build_path(seqs, workers: int, name: str):
    "`build_all` for a path of `PATHS` (a name ending in -gb: workers started without keeping freed memory)."
    if not name.endswith("-gb"): return build_all(seqs, workers, PATHS[name])
    cache_executor.pool_context = _pool_context_giving_memory_back
    try: return build_all(seqs, workers, PATHS[name])
    finally: cache_executor.pool_context = _pool_context


def same(a, b) -> bool:
    "Equal estimates: integer counts exactly, reasons as text, E / R / t within 1e-9."
    if not all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ARRAYS) or a.reason != b.reason: return False
    return all(np.allclose(getattr(a, k)[a.ok], getattr(b, k)[b.ok], rtol=0, atol=1e-9) for k in ("E", "R", "t"))


def warm_up(seqs) -> float:
    "Start the workers' server once (what the first `prepare` of a process pays), on one pair; its seconds."
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_essential_cache(seqs[0].frames[:2], seqs[0].K, [(0, 1)], Path(tmp) / "c.npz",
                                 size=fivepoint_size(seqs[0].size), workers=2, progress=False)
        return time.perf_counter() - t0


def speed(seqs, args):
    rows, ref = [], None
    start = warm_up(seqs)
    for rep in range(args.repeat):
        names = args.paths if rep % 2 == 0 else args.paths[::-1]          # alternate the order between repeats
        for w in args.workers:
            for name in names:
                at_start = load()
                dt, n, det, cpu, caches = build_path(seqs, w, name)
                if ref is None: ref = caches
                ok = all(same(a, b) for a, b in zip(caches, ref))
                rows.append((name, w, n, dt, det, cpu, ok, at_start + " / " + load()))
                print(f"  {name:12s} workers {w}: {dt:6.2f} s  ({rows[-1][7]})", file=sys.stderr, flush=True)
    print(f"\nfive-point cache as `prepare` builds it: {len(seqs)} x KITTI 06 (51 frames 1226x370), E at "
          f"{fivepoint_size(seqs[0].size)[1]}x{fivepoint_size(seqs[0].size)[0]}, OpenCV {cv2.__version__}, "
          f"{len(os.sched_getaffinity(0))} cores")
    print(f"{'path':12s} {'workers':>7s} {'pairs':>6s} {'seconds':>8s} {'pairs/s':>8s} {'SIFT runs':>9s} {'cpu s':>7s} "
          f"{'pairs/cpu-s x2':>14s} {'same E':>6s}  load average (at start / at end)")
    print(f"(not in the rows: {start:.1f} s to start the workers' server and build one pair, once per process)")
    for name, w, n, dt, det, cpu, ok, ld in rows:
        print(f"{name:12s} {w:7d} {n:6d} {dt:8.2f} {n / dt:8.1f} {det:9d} {cpu:7.1f} {2 * n / cpu:14.1f} {str(ok):>6s}  {ld}")
    for w in args.workers:
        r = {name: (n / dt, 2 * n / cpu) for name, ww, n, dt, det, cpu, ok, ld in rows if ww == w}
        if "per-frame" in r and len(r) > 1:
            print(f"workers {w}: per-frame / " + ", ".join(f"{k}: {r['per-frame'][0] / v[0]:.2f}x wall, "
                                                        f"{r['per-frame'][1] / v[1]:.2f}x cpu" for k, v in r.items() if k != "per-frame"))


def profile(seq):
    "CPU and wall milliseconds of each stage of the pairs of one sequence, in this process, one thread, freed memory kept."
    cv2.setNumThreads(1)
    cache_executor.keep_freed_memory()                        # as in the workers
    size = fivepoint_size(seq.size)
    pairs = plan_pairs(seq)
    units = sorted({(min(a, b), max(a, b)) for a, b in pairs})
    frames = sorted({i for u in units for i in u})
    K = fp.scale_K(check_intrinsics(seq.K), seq.size, size)
    T = {}

    def timed(key, fn, *a, **k):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn(*a, **k)
        c, w = T.get(key, (0.0, 0.0)); T[key] = (c + time.process_time() - c0, w + time.perf_counter() - w0)
        return out

    fp.detect_features(fp.resize_gray(cv2.cvtColor(read_frame(seq.frames[0]), cv2.COLOR_RGB2GRAY), size))   # warm-up
    feats = {}
    for i in frames:
        rgb = timed("decode PNG (read_frame)", read_frame, seq.frames[i])
        g = timed("grey + resize to 832x251", lambda x: fp.resize_gray(cv2.cvtColor(x, cv2.COLOR_RGB2GRAY), size), rgb)
        feats[i] = timed("SIFT detect + describe", fp.detect_features, g, 8000)
    n_kp = np.mean([len(f.xy) for f in feats.values()])
    for a, b in units:
        fa, fb = feats[a], feats[b]
        timed("descriptor distances (matrix product)", lambda: fa.desc @ (-2 * fb.desc.T))
        i, j = timed("matching (match_features, all of it)", fp.match_features, fa.desc, fb.desc, 0.8, True)
        pa, pb = fa.xy[i].astype(np.float64), fb.xy[j].astype(np.float64)
        E, mask = timed("five-point MAGSAC (findEssentialMat)", cv2.findEssentialMat, pa, pb, K, method=cv2.USAC_MAGSAC,
                        prob=0.999, threshold=0.5, maxIters=1000)
        inl = mask.reshape(-1) > 0
        timed("recoverPose (cheirality)", cv2.recoverPose, E[:3], pa[inl], pb[inl], K)
        timed("essential_from_matches (all of it)", fp.essential_from_matches, pa, pb, K, with_E=False)
    prod = T.pop("descriptor distances (matrix product)")
    match = T.pop("matching (match_features, all of it)")
    efm = T.pop("essential_from_matches (all of it)")
    T["matching: descriptor distances (matrix product)"] = prod
    T["matching: nearest, second, ratio test, cross check"] = (match[0] - prod[0], match[1] - prod[1])
    five, rp = T["five-point MAGSAC (findEssentialMat)"], T["recoverPose (cheirality)"]
    T["checks and parallax (rest of essential_from_matches)"] = (efm[0] - five[0] - rp[0], efm[1] - five[1] - rp[1])
    nu = len(units)
    per_unit = {k: (c * 1e3 / nu, w * 1e3 / nu) for k, (c, w) in T.items()}
    total = sum(c for c, _ in per_unit.values())
    print(f"\nwhere the time of a pair goes (per-frame path: each of the {len(frames)} frames detected once, {nu} "
          f"symmetric pairs = {len(pairs)} pairs; {n_kp:.0f} SIFT keypoints per frame at {size[1]}x{size[0]}; one "
          f"thread, this process, freed memory kept as in the workers; {load()})")
    print(f"{'stage':55s} {'cpu ms/pair':>11s} {'wall ms/pair':>12s} {'share':>6s}")
    for k, (c, w) in per_unit.items():
        print(f"{k:55s} {c:11.1f} {w:12.1f} {100 * c / total:5.0f}%")
    print(f"{'total per symmetric pair':55s} {total:11.1f}")
    per_pair = len(pairs) / nu
    print(f"ceiling on 2 idle cores: 2 x 1000 / {total:.0f} ms x {per_pair:.2f} pairs per symmetric pair = "
          f"{2000 / total * per_pair:.1f} pairs/s; without any SIFT at all: "
          f"{2000 / (total - per_unit['SIFT detect + describe'][0]) * per_pair:.1f} pairs/s")


def _detect_in_worker(keep: bool, frames: list, size) -> tuple:
    "In a fresh process: CPU ms and page faults per frame of detection tasks of two frames (as the per-frame path sends)."
    import pickle
    import resource
    if keep: cache_executor.keep_freed_memory()
    cv2.setNumThreads(1)
    job = dict(image_size=None, size=size, est=dict(max_features=8000))
    cache_executor.detect_frames(dict(job, frames={0: frames[0]}))                       # warm-up
    c0, f0 = time.process_time(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for i in range(0, len(frames) - 1, 2):
        pickle.dumps(cache_executor.detect_frames(dict(job, frames={i: frames[i], i + 1: frames[i + 1]})))
    n = 2 * (len(frames) // 2)
    return (time.process_time() - c0) * 1e3 / n, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / n


def malloc_effect(seq, repeat: int = 2):
    "Detection in a worker process with freed memory kept (`cache_executor.keep_freed_memory`, the workers' default) or given back."
    import multiprocessing as mp
    frames, size = [str(f) for f in seq.frames[:24]], fivepoint_size(seq.size)
    print(f"\nSIFT detection tasks in a fresh worker process (24 frames, two per task, at {size[1]}x{size[0]}), "
          "alternating; freed memory kept by mallopt or given back to the system (glibc's default)")
    print(f"{'freed memory':14s} {'cpu ms/frame':>12s} {'page faults/frame':>17s}  load average")
    with mp.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        for _ in range(repeat):
            for keep in (False, True):
                c, f = pool.apply(_detect_in_worker, (keep, frames, size))
                print(f"{'kept' if keep else 'given back':14s} {c:12.0f} {f:17.0f}  {load()}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    ap.add_argument("--copies", type=int, default=4, help="sequences, each a copy of the slice (4: 392 pairs)")
    ap.add_argument("--repeat", type=int, default=1, help="run every row N times (alternating the order of the paths)")
    ap.add_argument("--profile-only", action="store_true", help="only the profile of a pair and the detection tasks")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        seqs = KittiOdometry(make_tree(Path(tmp), args.copies)).sequences
        for s in seqs: sequence_motion(s)                     # the motion plan's measurement, outside the timing
        if not args.profile_only: speed(seqs, args)
        profile(seqs[0])
        malloc_effect(seqs[0])


if __name__ == "__main__":
    main()
