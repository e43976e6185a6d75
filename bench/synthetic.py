"""Frames per second of the synthetic driving world on one CPU core.

    python bench/synthetic.py [--frames 60] [--sizes 128x416 375x1242] [--ss 1 2]

Prints one row per (size, ss): world build time, render-only ms/frame (wall median and best, and
process CPU time, which is less disturbed by other jobs on a shared machine) and frames/s, and
render + PNG encode + atomic write (`make_synthetic_dataset`, one worker) frames/s.
The target is >= 30 frames/s at 416x128 on one core.
"""
import os
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse
import statistics
import tempfile
import time

import cv2
import torch

cv2.setNumThreads(1)
torch.set_num_threads(1)

from epipolar_sfm.street import SyntheticStreet
from epipolar_sfm.synthetic import make_synthetic_dataset


def bench(size, ss, n_frames, seed=0):
    t0 = time.perf_counter()
    world = SyntheticStreet(seed, 0, n_frames, size=size, ss=ss)
    build = time.perf_counter() - t0
    world.render(0)                                              # warm caches
    times = []
    c0 = time.process_time()
    for i in range(n_frames):
        t0 = time.perf_counter()
        world.render(i)
        times.append(time.perf_counter() - t0)
    cpu = (time.process_time() - c0) / n_frames
    with tempfile.TemporaryDirectory() as tmp:
        n_write = max(10, n_frames // 2)
        s = make_synthetic_dataset(tmp, 1, n_write, size=size, seed=seed, ss=ss, progress=False)
        write_fps = n_write / s["seconds"] if s["seconds"] else float("inf")
    med = statistics.median(times)
    return dict(size=f"{size[1]}x{size[0]}", ss=ss, build_s=build, med_ms=med * 1e3, best_ms=min(times) * 1e3,
                fps=1 / med, cpu_ms=cpu * 1e3, cpu_fps=1 / cpu, write_fps=write_fps)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--sizes", nargs="+", default=["128x416"])
    p.add_argument("--ss", nargs="+", type=int, default=[1, 2])
    a = p.parse_args()
    rows = []
    for sz in a.sizes:
        H, W = (int(x) for x in sz.split("x"))
        for ss in a.ss:
            rows.append(bench((H, W), ss, a.frames))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (the numbers are single-threaded)")
    print(f"{'size WxH':>10} {'ss':>3} {'build s':>8} {'wall ms':>8} {'best ms':>8} {'wall fps':>9} "
          f"{'cpu ms':>7} {'cpu fps':>8} {'write fps':>10}")
    for r in rows:
        print(f"{r['size']:>10} {r['ss']:>3} {r['build_s']:8.3f} {r['med_ms']:8.1f} {r['best_ms']:8.1f} {r['fps']:9.1f} "
              f"{r['cpu_ms']:7.1f} {r['cpu_fps']:8.1f} {r['write_fps']:10.1f}")
    print("wall: median per frame; cpu: process CPU time per frame (one thread); write: render + PNG + atomic write")


if __name__ == "__main__":
    main()
