"""Time the training step of `epipolar_sfm` (the trainer's own: `trainer.train_step` on `trainer.build_nets`) in
several configurations, alternating with the peer's step (SfmLearner-Pytorch, `shared/peers/sfmlearner_pytorch/
time_step.py`) in the same run, so that the ratio is measured under the same load.

Usage: python bench/step.py [--variant final] [--batch 4] [--size 128 416] [--iters 5] [--warmup 2] [--rounds 2]
                            [--width 1] [--dtypes fp32,bf16] [--formats nchw,channels_last] [--compile] [--device cpu|cuda]
                            [--no-peer] [--breakdown] [--scales upsample:4,per-scale:4,upsample:1]

Prints one JSON line per configuration and round:
  {"variant", "dtype", "memory_format", "compile", "ms_per_step", "snippets_per_s", "gflop_per_step", "gflop_per_s"}
and one per peer run: {"peer": "SfmLearner-Pytorch", "ms_per_step": {"fp32", "bf16"}}; then a summary table with
the best step of each side and their ratio. GFLOP from torch's FlopCounterMode (one float32 step; convolutions and
matmuls only). Times are medians over --iters steps after --warmup. The machine may be shared: compare within a run.
--breakdown adds the depth net, the pose net and the loss alone (forward + backward) for each configuration.
--scales times the multi-scale loss in other forms (`LossConfig.multiscale:n_scales`; default: the variant's own):
upsample:4 is the paper's four scales upsampled to full resolution, per-scale:4 SfmLearner's scales at their own
resolution, upsample:1 the full resolution alone. Only the first is the method; the others price its upsampling.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from epipolar_sfm.config import TrainConfig
from epipolar_sfm.core import finite_checks
from epipolar_sfm.epipolar import essential_from_pose
from epipolar_sfm.geometry import pose_vec2mat
from epipolar_sfm.losses import total_loss
from epipolar_sfm.nets import autocast, batch_to, variant
from epipolar_sfm.trainer import build_nets, train_step

PEER = Path(__file__).resolve().parents[2] / "shared" / "peers" / "sfmlearner_pytorch" / "time_step.py"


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


def sync(dev):
    if dev.type == "cuda": torch.cuda.synchronize()


def timeit(fn, iters, warmup, dev):
    for _ in range(warmup): fn()
    sync(dev)
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter(); fn(); sync(dev); ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def gflop(fn):
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops() / 1e9


class Step:
    """One configuration of the trainer's step: the networks and Adam of `trainer.build_nets`, timed through
    `trainer.train_step` itself (gradient norm, finiteness check, Adam), with the finiteness tests of the inputs off
    as in the training loop."""
    def __init__(self, cfg: TrainConfig, batch, dev):
        self.dev, self.dtype, self.cfg, self.v = dev, cfg.precision, cfg, cfg.variant_spec()
        self.nets, self.opt, self.scaler = build_nets(cfg, dev)
        self.nets.train()
        self.mf = torch.channels_last if cfg.memory_format == "channels_last" else None
        self.fwd = torch.compile(self.nets) if cfg.compile else self.nets
        tgt, srcs, K, E, ok = batch
        self.batch = batch_to(dict(tgt=tgt, srcs=srcs, K=K, E=E, E_ok=ok), dev, self.mf)
        self.tgt, self.srcs, self.K, self.E, self.ok = (self.batch[k] for k in ("tgt", "srcs", "K", "E", "E_ok"))

    def ac(self): return autocast(self.dev, self.dtype)

    def step(self):
        with finite_checks(False):
            ok, _ = train_step(self.fwd, self.batch, self.opt, self.v.loss, self.cfg.lr, self.dtype, self.scaler, self.cfg.grad_clip)
        if not ok: raise RuntimeError("bench/step.py: a non-finite loss or gradient in the timed step")

    def parts(self):
        "depth net, pose net, loss alone: forward + backward each."
        n, S = self.v.net.n_views, self.srcs.shape[1]
        x_d = torch.cat([self.tgt, self.srcs[:, 0]], 1) if n == 2 else torch.cat([self.tgt, *self.srcs.unbind(1)][:n], 1)
        if n == 2: x_d = torch.cat([x_d, torch.cat([self.tgt, self.srcs[:, 1]], 1)], 0)
        x_p = torch.cat([self.tgt, *self.srcs.unbind(1)], 1)
        with torch.no_grad(), self.ac():
            fixed_d, fixed_p = self.nets(self.tgt, self.srcs)
        fixed_d = [[d.float() for d in p] for p in fixed_d]
        def depth():
            with self.ac(): out = self.nets.depth_net(x_d)
            sum(d.float().mean() for d in out).backward()
        def pose():
            with self.ac(): out = self.nets.pose_net(x_p)
            out.float().square().sum().backward()
        def loss():
            d = [[x.clone().requires_grad_() for x in p] for p in fixed_d]
            q = fixed_p.float().clone().requires_grad_()
            total_loss(self.tgt, self.srcs, d, q, self.K, self.E, self.ok, self.v.loss)[0].backward()
        return dict(depth=depth, pose=pose, loss=loss)


def run_peer(iters, warmup):
    if not PEER.is_file(): return {"peer": "SfmLearner-Pytorch", "error": f"{PEER} not found"}
    r = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(PEER.parent)!r}); import time_step; "
                        f"time_step.main(iters={iters}, warmup={warmup})"], capture_output=True, text=True, timeout=1800)
    line = [l for l in r.stdout.splitlines() if l.startswith("{")]
    if r.returncode or not line: return {"peer": "SfmLearner-Pytorch", "error": r.stderr[-300:]}
    return json.loads(line[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="final")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--width", type=float, default=None, help="channel multiplier of both nets (the CPU presets: 0.25)")
    ap.add_argument("--size", type=int, nargs=2, default=(128, 416), metavar=("H", "W"))
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="ours and the peer's, alternately, this many times")
    ap.add_argument("--dtypes", default=None, help="comma list of fp32, bf16, fp16 (default: fp32,bf16; cuda: bf16)")
    ap.add_argument("--formats", default="nchw,channels_last")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile'd networks")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--breakdown", action="store_true")
    ap.add_argument("--scales", default=None, help="comma list of MULTISCALE:N_SCALES loss forms to time (default: the variant's)")
    a = ap.parse_args(argv)
    if a.threads: torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    B, (H, W) = a.batch, a.size
    v = variant(a.variant)
    if a.width is not None: v = dataclasses.replace(v, net=dataclasses.replace(v.net, width=a.width))
    dtypes = (a.dtypes or ("bf16" if dev.type == "cuda" else "fp32,bf16")).split(",")
    own = f"{v.loss.multiscale}:{v.loss.n_scales}"
    scales = (a.scales or own).split(",")
    for sc in scales:
        ms, _, n = sc.partition(":")
        if ms not in ("upsample", "per-scale") or not n.isdigit() or int(n) < 1:
            raise SystemExit(f"--scales: expected MULTISCALE:N_SCALES with upsample or per-scale and N >= 1, got {sc!r}")
    net = {} if a.width is None else {"width": a.width}
    def train_config(dtype, fmt, compile_, sc):
        loss = dict(multiscale=sc.split(":")[0], n_scales=int(sc.split(":")[1]))
        return TrainConfig(variant=a.variant, net=net, loss=loss, precision=dtype, memory_format=fmt, compile=compile_,
                           batch_size=B, size=(H, W), device=a.device)
    configs = [(d, f, c, sc) for sc in scales for c in ([False, True] if a.compile else [False]) for f in a.formats.split(",")
               for d in dtypes]
    peer = not a.no_peer and dev.type == "cpu"
    print(f"# torch {torch.__version__}, threads {torch.get_num_threads()}, device {dev}, batch {B}, {H}x{W}, "
          f"variant {a.variant}, width {v.net.width}, median of {a.iters} after {a.warmup}", flush=True)
    batch = make_batch(B, H, W)
    steps = {cfg: Step(train_config(*cfg), batch, dev) for cfg in configs}
    fl = gflop(Step(train_config("fp32", "nchw", False, own), batch, dev).step)
    ours, theirs = [], []
    for r in range(a.rounds):
        for cfg, s in steps.items():
            t = timeit(s.step, a.iters, a.warmup, dev)
            row = dict(variant=a.variant, dtype=cfg[0], memory_format=cfg[1], compile=cfg[2], scales=cfg[3], ms_per_step=round(t * 1000, 1),
                       snippets_per_s=round(B / t, 2), gflop_per_step=round(fl, 1), gflop_per_s=round(fl / t, 1), round=r)
            if a.breakdown:
                row["parts_ms"] = {k: round(timeit(f, a.iters, 1, dev) * 1000, 1) for k, f in s.parts().items()}
            print(json.dumps(row), flush=True); ours.append(row)
        if peer:
            p = run_peer(a.iters, a.warmup); p["round"] = r
            print(json.dumps(p), flush=True); theirs.append(p)
    method = [r for r in ours if r["scales"] == own] or ours        # the best step of the method's own loss
    best = min(method, key=lambda r: r["ms_per_step"])
    print(f"\n{'configuration':48s} {'ms/step (best of rounds)':>26s}")
    for cfg in configs:
        rs = [r for r in ours if (r["dtype"], r["memory_format"], r["compile"], r["scales"]) == cfg]
        print(f"{a.variant + ' ' + ' '.join(map(str, cfg)):48s} {min(r['ms_per_step'] for r in rs):26.1f}")
    if theirs and all("ms_per_step" in p for p in theirs):
        pv = [x for p in theirs for x in p["ms_per_step"].values() if isinstance(x, (int, float))]
        pb = min(pv)
        print(f"{'SfmLearner-Pytorch (best of fp32, bf16)':48s} {pb:26.1f}")
        print(f"\nbest {a.variant} step / best peer step = {best['ms_per_step']:.0f} / {pb:.0f} = {best['ms_per_step'] / pb:.2f}"
              f"   ({best['gflop_per_s']:.0f} GFLOP/s reached by ours; {fl:.1f} GFLOP per step)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
