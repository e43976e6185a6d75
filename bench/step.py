"""Forward+backward time of DepthNet and PoseNet, and of a full training step with the `final` loss.

Usage: python bench/step.py [--batch 4] [--size 128 416] [--iters 5] [--warmup 2] [--threads N]
                            [--variant final] [--only depth,pose,loss,step]

Compares float32 with `torch.autocast(<device>, torch.bfloat16)`, each in the default (NCHW) and the
channels_last memory format. Rows:
  depth  DepthNet(n_views) forward + backward on one pass, (B, 3*n_views, H, W)
  pose   PoseNet(3) forward + backward, (B, 9, H, W)
  loss   losses.total_loss forward + backward alone (the nets' outputs held fixed)
  step   the training step: depth passes (one batch of S*B for a 2-view net) + pose + loss + backward
         + Adam step
Times are medians over --iters runs after --warmup runs; GFLOP from torch's FlopCounterMode (float32
run), so GFLOP/s = GFLOP / median time. The machine may be shared: compare ratios within one run.
"""
from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import torch

from epipolar_sfm.epipolar import essential_from_pose
from epipolar_sfm.geometry import pose_vec2mat
from epipolar_sfm.losses import total_loss
from epipolar_sfm.nets import depth_passes, variant


def make_batch(B, H, W, S=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    tgt = torch.rand(B, 3, H, W, generator=g)
    srcs = torch.rand(B, S, 3, H, W, generator=g)
    f = 0.58 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, 1.9 * f * H / W, (H - 1) / 2], [0, 0, 1]]).expand(B, 3, 3).contiguous()
    vec = torch.zeros(B * S, 6); vec[:, 2] = torch.tensor([1.0, -1.0]).repeat(B); vec[:, 3:] = 0.01 * torch.randn(B * S, 3, generator=g)
    E = essential_from_pose(pose_vec2mat(vec)).reshape(B, S, 3, 3)
    ok = torch.ones(B, S, dtype=torch.bool)
    return tgt, srcs, K, E, ok


def timeit(fn, iters, warmup):
    for _ in range(warmup): fn()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter(); fn(); ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def gflop(fn):
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops() / 1e9


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--size", type=int, nargs=2, default=(128, 416), metavar=("H", "W"))
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--variant", default="final")
    ap.add_argument("--only", default="depth,pose,loss,step")
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args(argv)
    if a.threads: torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    B, (H, W) = a.batch, a.size
    v = variant(a.variant)
    rows = a.only.split(",")
    tgt, srcs, K, E, ok = [x.to(dev) for x in make_batch(B, H, W)]
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {dev}, batch {B}, {H}x{W}, "
          f"variant {a.variant}, iters {a.iters} (median), warmup {a.warmup}")

    results = []
    flops = {}
    for fmt in ("nchw", "channels_last"):
        mf = torch.channels_last if fmt == "channels_last" else torch.contiguous_format
        torch.manual_seed(0)
        dnet, pnet = [m.to(dev).train().to(memory_format=mf) for m in v.net.build()]
        opt = torch.optim.Adam([*dnet.parameters(), *pnet.parameters()], lr=2e-4)
        cv = lambda x: x.contiguous(memory_format=mf)
        t_, s_ = cv(tgt), [cv(s) for s in srcs.unbind(1)]
        x_depth = cv(torch.cat([tgt, *srcs.unbind(1)][: v.net.n_views], 1))
        x_pose = cv(torch.cat([tgt, *srcs.unbind(1)], 1))
        with torch.no_grad():
            fixed_disps = [[d.detach() for d in p] for p in depth_passes(dnet, t_, s_)]
            fixed_pose = pnet(x_pose).detach()
        for prec in ("fp32", "bf16"):
            ac = ((lambda: torch.autocast(dev.type, torch.bfloat16)) if prec == "bf16" else contextlib.nullcontext)

            def f_depth():
                with ac(): out = dnet(x_depth)
                sum(d.float().mean() for d in out).backward()

            def f_pose():
                with ac(): out = pnet(x_pose)
                out.float().square().sum().backward()

            def f_loss():
                disps = [[d.clone().requires_grad_() for d in p] for p in fixed_disps]
                pose = fixed_pose.clone().requires_grad_()
                with ac(): loss, _ = total_loss(t_, s_, disps, pose, K, E, ok, v.loss)
                loss.backward()

            def f_step():
                opt.zero_grad(set_to_none=True)
                with ac():
                    disps = depth_passes(dnet, t_, s_)
                    pose = pnet(x_pose)
                    loss, _ = total_loss(t_, s_, disps, pose, K, E, ok, v.loss)
                loss.backward()
                opt.step()

            fns = dict(depth=f_depth, pose=f_pose, loss=f_loss, step=f_step)
            for name in rows:
                fn = fns[name]
                if name not in flops and prec == "fp32" and fmt == "nchw":
                    dnet.zero_grad(); pnet.zero_grad()
                    flops[name] = gflop(fn)
                t = timeit(fn, a.iters, a.warmup)
                results.append((name, fmt, prec, t))
                print(f"  {name:5s} {fmt:13s} {prec}: {t * 1000:8.1f} ms", flush=True)

    # table
    print()
    print(f"{'item':6s} {'GFLOP':>7s} | " + " | ".join(f"{f'{fmt} {p}':>26s}" for fmt in ("nchw", "channels_last") for p in ("fp32", "bf16")))
    for name in rows:
        cells = []
        base = next(t for n, f, p, t in results if n == name and f == "nchw" and p == "fp32")
        for fmt in ("nchw", "channels_last"):
            for p in ("fp32", "bf16"):
                t = next(t for n, f, pp, t in results if n == name and f == fmt and pp == p)
                gfs = f"{flops[name] / t:5.0f}" if flops[name] >= 0.05 else "    -"
                cells.append(f"{t * 1000:7.0f} ms {gfs} GF/s x{base / t:4.2f}")
        print(f"{name:6s} {flops[name]:7.1f} | " + " | ".join(f"{c:>26s}" for c in cells))
    print("(x = speed-up over nchw fp32; GF/s = float32 FLOP count / time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
