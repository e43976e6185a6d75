"""Snippets per second from the DataLoader at 416x128, with 0, 1 and 2 workers, on the synthetic world.

    python bench/loader.py [--data DIR] [--frames 40] [--batches 30] [--batch-size 4]

Without --data it renders a small synthetic dataset (2 sequences) into a temporary folder first and builds its
five-point cache. Compare the result with bench/step.py (forward + backward of one training step): the loader must
deliver a batch faster than the step consumes it.
"""
import argparse
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from epipolar_sfm.data import KittiOdometry, SnippetDataset, build_cache, collate_snippets


def bench(ds, workers, batches, batch_size):
    dl = DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate_snippets,
                    persistent_workers=False, drop_last=True)
    it = iter(dl)
    next(it)                                   # start-up (worker spawn) is not counted
    t0, n = time.perf_counter(), 0
    for _ in range(batches):
        try: b = next(it)
        except StopIteration:
            it = iter(dl); b = next(it)
        n += b["tgt"].shape[0]
    return n / (time.perf_counter() - t0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=None, help="a KITTI odometry-layout folder (default: render a synthetic one)")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--batches", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    a = p.parse_args()
    tmp = None
    if a.data is None:
        from epipolar_sfm.synthetic import make_synthetic_dataset
        tmp = tempfile.TemporaryDirectory()
        a.data = Path(tmp.name) / "synth"
        t0 = time.perf_counter()
        make_synthetic_dataset(a.data, n_sequences=2, n_frames=a.frames, size=(128, 416), seed=0)
        print(f"rendered 2 x {a.frames} synthetic frames in {time.perf_counter() - t0:.1f} s")
    seqs = KittiOdometry(a.data).sequences
    for s in seqs:
        if not s.cache_path((128, 416)).exists(): build_cache(s, size=(128, 416), progress=False)
    ds = SnippetDataset(seqs, size=(128, 416), augment=True)
    torch.set_num_threads(1)
    print(f"\n{len(ds)} snippets, 416x128, batch {a.batch_size}, augmentation on")
    print(f"{'workers':>8} | {'snippets/s':>10} | {'ms/batch':>9}")
    print("-" * 34)
    for w in a.workers:
        sps = bench(ds, w, a.batches, a.batch_size)
        print(f"{w:>8} | {sps:>10.1f} | {1000 * a.batch_size / sps:>9.1f}")


if __name__ == "__main__":
    main()
