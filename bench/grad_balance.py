"""What drives the depth net at the start: the gradient norm over the depth network's parameters of each part of the
objective (the data term: photometric + SSIM; lambda_s x smoothness; lambda_d x depth consistency), at the initial
weights of a seed, on a few batches of a training world. Prints a table (one row per variant and batch).

    python bench/grad_balance.py --data runs/synthetic-cpu-claims/data/world-0-train     # the claims study's world
    python bench/grad_balance.py --data runs/kitti360-cpu/data/train --variants final final+ --loss '{"automask_threshold": 0.05}'

Its table on the claims study's world (seed 0, first batch) and what it shows are in nbs/17_losses.ipynb, under the
final+ diagnosis.
"""
from __future__ import annotations

import argparse
import json

import torch


def grad_norms(cfg, batch) -> dict:
    "The gradient norm over the depth net of the data term, lambda_s x smoothness and lambda_d x consistency."
    from epipolar_sfm.losses import total_loss
    from epipolar_sfm.trainer import build_nets
    nets, _, _ = build_nets(cfg, torch.device("cpu"))
    lc = cfg.variant_spec().loss
    data_only = lc.replace(lambda_smooth=0.0, lambda_depth=0.0)
    out = {}
    for part, c in (("data", data_only), ("smooth", lc.replace(lambda_depth=0.0)), ("consistency", lc.replace(lambda_smooth=0.0))):
        nets.zero_grad()
        disps, poses = nets(batch["tgt"], batch["srcs"])
        args = (batch["tgt"], batch["srcs"], disps, poses, batch["K"], batch["E"], batch["E_ok"])
        t = total_loss(*args, c)[0]
        if part != "data": t = t - total_loss(*args, data_only)[0]     # the part alone, through the same graph
        t.backward()
        out[part] = float(torch.sqrt(sum((p.grad ** 2).sum() for p in nets.depth_net.parameters() if p.grad is not None)))
    return out


def main(argv=None):
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.trainer import build_datasets
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a prepared training folder (synthetic world, frame folder, KITTI)")
    p.add_argument("--variants", nargs="+", default=["final", "first-order", "final+"])
    p.add_argument("--loss", default="{}", help="LossConfig overrides as JSON, for the final+ rows only")
    p.add_argument("--size", type=int, nargs=2, default=(64, 208))
    p.add_argument("--width", type=float, default=0.25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batches", type=int, default=3, help="batches of 4 snippets, evenly spaced over the data")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'variant':14s} {'batch':>5s} {'data':>8s} {'smooth':>8s} {'consist.':>8s} {'smooth/data':>11s}")
    for v in a.variants:
        loss = json.loads(a.loss) if v == "final+" else {}
        cfg = TrainConfig(data=a.data, variant=v, net={"width": a.width}, loss=loss, size=tuple(a.size), seed=a.seed,
                          workers=0, augment=False)
        tr, _ = build_datasets(cfg)
        step = max(1, (len(tr) - 4) // max(1, a.batches))
        for k in range(a.batches):
            batch = collate_snippets([tr[k * step + i] for i in range(4)])
            g = grad_norms(cfg, batch)
            print(f"{v:14s} {k:5d} {g['data']:8.3g} {g['smooth']:8.3g} {g['consistency']:8.3g} {g['smooth'] / g['data']:11.3g}",
                  flush=True)


if __name__ == "__main__":
    main()
