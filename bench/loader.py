"""Snippets per second of the training data: your own frames (the real KITTI-360 slice, 1408x376) against the
synthetic world, at the same training size and flags.

    python bench/loader.py [--size 64 208] [--batches 40] [--workers 0 2] [--train-steps 40]

Rows, one run (compare the ratios, not the absolute numbers: the machine is shared and noisy):
  * loader: the DataLoader alone (persistent workers, augmentation on), batches of 4;
  * train: `epipolar-sfm train`'s own snippets/s (log.csv) over --train-steps steps of `final` at width 0.25
    (what a user sees; 0 skips it).
Sources: the synthetic world rendered at the training size (what the presets train on); the KITTI-360 frames as
`prepare` leaves them (the resized store); the same frames decoded from the full-resolution originals (the loader
without the store, `SnippetDataset(store=False)`).
"""
import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from epipolar_sfm.core import fixture  # noqa: E402
from epipolar_sfm.data import FrameFolder, KittiOdometry, SnippetDataset, collate_snippets  # noqa: E402
from epipolar_sfm.frame_store import write_frame_store  # noqa: E402
from epipolar_sfm.prepare import build_cache, fivepoint_size  # noqa: E402


def bench(ds, workers, batches, batch_size):
    dl = DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=workers, collate_fn=collate_snippets,
                    persistent_workers=workers > 0, drop_last=True)
    it = iter(dl)
    next(it)                                   # start-up (worker spawn) is not counted
    t0, n = time.perf_counter(), 0
    for _ in range(batches):
        try: b = next(it)
        except StopIteration:
            it = iter(dl); b = next(it)
        n += b["tgt"].shape[0]
    return n / (time.perf_counter() - t0)


def train_rate(data, size, steps, out, store=True):
    "snippets/s that `train` logs (mean over its log rows after the first), for `final` at width 0.25."
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.trainer import train
    if not store:                              # hide the store: the loader decodes the originals
        for d in Path(data).glob(".frames"): d.rename(d.with_name(".frames-hidden"))
    try:
        cfg = TrainConfig(data=str(data), size=size, net={"width": 0.25}, lr=1e-3, steps=steps, workers=0, log_every=5,
                          progress=False, tensorboard="off", out=str(out))
        train(cfg)
    finally:
        for d in Path(data).glob(".frames-hidden"): d.rename(d.with_name(".frames"))
    import pandas as pd
    lg = pd.read_csv(Path(out) / "log.csv")
    lg = lg[lg.kind == "train"]
    return float(lg.snippets_per_s.iloc[1:].mean())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", nargs=2, type=int, default=[64, 208], metavar=("H", "W"))
    p.add_argument("--batches", type=int, default=40)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    p.add_argument("--train-steps", type=int, default=40)
    a = p.parse_args()
    size = tuple(a.size)
    k360 = fixture("kitti360_slice")
    if k360 is None: sys.exit("fixture kitti360_slice not found (shared/fixtures)")
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    try:
        from epipolar_sfm.synthetic import make_synthetic_dataset
        synth = tmp / "synth"
        make_synthetic_dataset(synth, n_sequences=1, n_frames=50, size=size, seed=0, progress=False)
        for s in KittiOdometry(synth).sequences: build_cache(s, size=None, train_size=size, workers=0, progress=False)
        own = tmp / "own"; own.mkdir()
        for f in sorted((k360 / "frames").glob("*.png")): shutil.copy(f, own / f.name)
        shutil.copy(k360 / "K.txt", own / "K.txt")
        seq = FrameFolder(own).sequences[0]
        t0 = time.perf_counter()
        build_cache(seq, size=fivepoint_size(seq.size), train_size=size, workers=0, progress=False)
        write_frame_store(seq, size, progress=False)
        print(f"prepared the 50 KITTI-360 frames (motion, five-point at {fivepoint_size(seq.size)}, store) in "
              f"{time.perf_counter() - t0:.1f} s")
        sources = {"synthetic world": lambda st: SnippetDataset(KittiOdometry(synth), size=size, augment=True),
                   "own frames (store)": lambda st: SnippetDataset(FrameFolder(own), size=size, augment=True),
                   "own frames (originals)": lambda st: SnippetDataset(FrameFolder(own), size=size, augment=True, store=False)}
        rows = []
        for name, make in sources.items():
            ds = make(True)
            for w in a.workers:
                rows.append(dict(what="loader", source=name, workers=w, sps=bench(ds, w, a.batches, a.batch_size)))
        if a.train_steps:
            for name, data, store in (("synthetic world", synth, True), ("own frames (store)", own, True),
                                      ("own frames (originals)", own, False)):
                out = tmp / f"run-{len(rows)}"
                rows.append(dict(what="train", source=name, workers=0, sps=train_rate(data, size, a.train_steps, out, store)))
        print(f"\n{size[1]}x{size[0]}, batch {a.batch_size}, augmentation on, one torch thread")
        print(f"{'':7} | {'source':24} | {'workers':>7} | {'snippets/s':>10} | {'vs synthetic':>12}")
        print("-" * 74)
        for r in rows:
            ref = next(x["sps"] for x in rows if x["what"] == r["what"] and x["workers"] == r["workers"] and x["source"] == "synthetic world")
            print(f"{r['what']:7} | {r['source']:24} | {r['workers']:>7} | {r['sps']:>10.1f} | {r['sps'] / ref:>11.2f}x")
        print(json.dumps(rows))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
