"""Held-out Abs Rel against wall-clock minutes of training, on the demo's world, for our variants and for
SfmLearner-Pytorch's own code (`shared/peers/sfmlearner_pytorch`, imported from there; see `bench/peer_baseline.py`).

Every row trains on the same batches (our `SnippetDataset` with the demo's augmentation, `ResumableSampler` of the
same seed), with 1 torch thread, for up to the largest budget, and keeps its networks at every budget: one 40-minute
run gives the rows of 2, 5, 10, 20 and 40 minutes. The clock counts training steps only (data loading included;
start-up, the checkpoints and the evaluation are not counted). Each kept checkpoint is then scored on the demo's
held-out world (30 frames, 208x64) with one protocol for every row: the target's depth, per-image median scaling over
the pixels with true depth, `depth_metrics.compute_depth_errors`, averaged over images (peer_baseline's `evaluate`).

    python bench/time_to_accuracy.py --rows peer final --minutes 40          # two rows, 40 min each (run two at a time)
    python bench/time_to_accuracy.py --rows peer final --minutes 10 --seed 1 # another seed at 10 minutes
    python bench/time_to_accuracy.py --table --results results/time-to-accuracy   # CSV, table and figure from the runs

Rows (`ROWS`; `--rows` picks them): `peer` is the peer's step at its defaults (width 1, Adam 2e-4, smoothness 0.1 of
the depth, fp32); `final*` the paper's variant with the regularisers ramped up over 300 steps at a width, lr and
smoothness weight; `sfmlearner` our baseline variant as the demo trains it. A finished budget of a run is not trained
again; a longer --minutes resumes the run where it stopped (our trainer resumes exactly; the peer's loop restarts from
its last kept budget with the optimizer state and the sampler's position).

Runs go to --runs/<row>-s<seed>/; `--table` reads every `scores.json` there (keeping the rows and invocations of runs
no longer on disk from the `curve.csv` and `meta.json` already in --results) and writes `curve.csv` (row, seed,
minutes, steps, metrics), `table.md` (mean Abs Rel per row and budget; our row against the peer's code) and
`time_to_accuracy.png` into --results, beside `meta.json` (kind "time-to-accuracy"). The table's last two lines are
fixed before the runs: our row (`OUR_ROW`, the demo's configuration) against the peer's code, and against our
`sfmlearner` at the same recipe (`SAME_RECIPE`: the same width, lr, schedule and warm-up), which is what the paper's
terms add.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent)); sys.path.insert(0, str(HERE))

import peer_baseline as pb                                    # noqa: E402  the peer's step and the common evaluation

BUDGETS = (2, 5, 10, 20, 40)
from epipolar_sfm.studies.demo import TTA_OURS as OUR_ROW, TTA_SAME_RECIPE as SAME_RECIPE   # noqa: E402  fixed before the runs
WARMUP = ("reg_warmup_steps", 300)
ROWS = {
    "peer": dict(kind="peer", label="SfmLearner-Pytorch code (width 1, lr 2e-4, smoothness 0.1)", lr=2e-4, smooth_weight=0.1),
    "peer-s0.01": dict(kind="peer", label="SfmLearner-Pytorch code, smoothness 0.01", lr=2e-4, smooth_weight=0.01),
    "final": dict(kind="ours", label="ours final, width 0.25, lr 1e-3", variant="final", width=0.25, lr=1e-3, loss={}),
    "final-s0.05": dict(kind="ours", label="ours final, width 0.25, lr 1e-3, smoothness 0.05", variant="final", width=0.25,
                        lr=1e-3, loss={"lambda_smooth": 0.05}),
    "final-s0.02": dict(kind="ours", label="ours final, width 0.25, lr 1e-3, smoothness 0.02", variant="final", width=0.25,
                        lr=1e-3, loss={"lambda_smooth": 0.02}),
    "final-w0.5": dict(kind="ours", label="ours final, width 0.5, lr 1e-3", variant="final", width=0.5, lr=1e-3, loss={}),
    "final-w0.5-s0.05": dict(kind="ours", label="ours final, width 0.5, lr 1e-3, smoothness 0.05", variant="final",
                             width=0.5, lr=1e-3, loss={"lambda_smooth": 0.05}),
    "final-w1": dict(kind="ours", label="ours final, width 1, lr 1e-3", variant="final", width=1.0, lr=1e-3, loss={}),
    "final-lr2e-3": dict(kind="ours", label="ours final, width 0.25, lr 2e-3", variant="final", width=0.25, lr=2e-3, loss={}),
    "final-frames4x": dict(kind="ours", label="ours final, width 0.25, lr 1e-3, 4x the training frames", variant="final",
                           width=0.25, lr=1e-3, loss={}, frames=4),
    "final-cos10": dict(kind="ours", label="ours final, width 0.25, lr 1e-3 to 0 (cosine over 1600 steps, about 10 min)",
                        variant="final", width=0.25, lr=1e-3, loss={}, schedule="cosine", steps=1600),
    "final-w0.5-lr2e-3": dict(kind="ours", label="ours final, width 0.5, lr 2e-3", variant="final", width=0.5, lr=2e-3, loss={}),
    "final-w0.5-cos10": dict(kind="ours", label="ours final, width 0.5, lr 1e-3 to 0 (cosine over 1100 steps, about 10 min)",
                             variant="final", width=0.5, lr=1e-3, loss={}, schedule="cosine", steps=1100),
    "final-w0.5-cos10-lr2e-3": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 1100 steps)",
                                    variant="final", width=0.5, lr=2e-3, loss={}, schedule="cosine", steps=1100),
    "final-w0.5-cos10-lr3e-3": dict(kind="ours", label="ours final, width 0.5, lr 3e-3 to 0 (cosine over 1100 steps)",
                                    variant="final", width=0.5, lr=3e-3, loss={}, schedule="cosine", steps=1100),
    "final-w0.5-cos10-lr2e-3-still": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 1100 steps), still mask 0.02 (beyond the paper)",
                                          variant="final", width=0.5, lr=2e-3, loss={"still_threshold": 0.02}, schedule="cosine", steps=1100),
    "final-w0.5-cos10-lr2e-3-automask": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 1100 steps), per-pixel minimum and auto-mask (monodepth2)",
                                             variant="final", width=0.5, lr=2e-3, loss={"min_reprojection": True, "automask": True},
                                             schedule="cosine", steps=1100),
    "final-w0.5-nobn-lr5e-4": dict(kind="ours", label="ours final, width 0.5, lr 5e-4, no batch norm (as the peer's networks)",
                                   variant="final", width=0.5, lr=5e-4, loss={}, net={"batch_norm": False, "pose_batch_norm": False}),
    "final-w0.5-cos10-lr2e-3-perscale": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 1400 steps), each scale's loss at its own resolution (SfMLearner's)",
                                             variant="final", width=0.5, lr=2e-3, loss={"multiscale": "per-scale"}, schedule="cosine", steps=1400),
    "final-w0.5-cos20-lr2e-3": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 2400 steps, about 20 min)",
                                    variant="final", width=0.5, lr=2e-3, loss={}, schedule="cosine", steps=2400),
    "final-w0.5-cos40-lr2e-3": dict(kind="ours", label="ours final, width 0.5, lr 2e-3 to 0 (cosine over 4800 steps, about 40 min)",
                                    variant="final", width=0.5, lr=2e-3, loss={}, schedule="cosine", steps=4800),
    "final-w0.5-prior": dict(kind="ours", label="ours final, width 0.5, lr 1e-3, five-point pose prior 1.0 (beyond the paper)",
                             variant="final", width=0.5, lr=1e-3, loss={"lambda_pose_prior": 1.0}),
    "final-w0.5-minrep": dict(kind="ours", label="ours final, width 0.5, lr 1e-3, per-pixel minimum over the sources (monodepth2)",
                              variant="final", width=0.5, lr=1e-3, loss={"min_reprojection": True}),
    "final-416": dict(kind="ours", label="ours final, width 0.25, lr 1e-3, 416x128 (the held-out world at 416x128)",
                      variant="final", width=0.25, lr=1e-3, loss={}, size=(128, 416)),
    "final-w0.5-b2": dict(kind="ours", label="ours final, width 0.5, lr 1e-3, batch 2", variant="final", width=0.5, lr=1e-3,
                          loss={}, batch=2),
    "sfmlearner": dict(kind="ours", label="ours sfmlearner, width 0.25, lr 1e-3, smoothness 0.005", variant="sfmlearner",
                       width=0.25, lr=1e-3, loss={"lambda_smooth": 0.005}),
    "sfmlearner-w0.5": dict(kind="ours", label="ours sfmlearner, width 0.5, lr 1e-3, smoothness 0.005 (the demo's)",
                            variant="sfmlearner", width=0.5, lr=1e-3, loss={"lambda_smooth": 0.005}),
}


def worlds(data: Path, seed: int, frames: int = 1, size=None) -> tuple:
    """The demo's training and held-out worlds (`demo.DEMO_PRESET`), with `frames` times the training frames, at `size`
    (H, W; None: the demo's) for both; rendered once."""
    import dataclasses as dc
    from epipolar_sfm.studies.ablation import Preset, make_benchmark
    from epipolar_sfm.studies.demo import DEMO_PRESET
    p, base = Preset(**DEMO_PRESET, steps=1), data
    if size is not None and tuple(size) != tuple(p.size):
        p = dc.replace(p, size=tuple(size)); data = data / f"size{p.size[1]}x{p.size[0]}"
    if frames != 1: p = dc.replace(p, train_frames=p.train_frames * frames)
    sub = data if frames == 1 else data / f"frames{p.train_frames}"
    import fcntl                                           # runs started together render (and cache) a world once
    sub.mkdir(parents=True, exist_ok=True)
    with open(sub / ".render.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        train_root, test_root = make_benchmark(sub, p, seed, workers=1, progress=False)
    return train_root, test_root if frames == 1 else worlds(base, seed, size=size)[1], tuple(p.size)


def _kept(run: Path, minutes: float) -> Path: return run / "kept" / f"min-{minutes:g}.pt"


# --------------------------------------------------------------------------------------------------- ours
def train_ours(spec, run: Path, train_root, size, budgets, seed):
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.checkpoints import read_checkpoint
    from epipolar_sfm.trainer import train
    for m in budgets:
        if _kept(run, m).is_file(): continue
        cfg = TrainConfig(data=str(train_root), variant=spec["variant"], size=size, batch_size=spec.get("batch", 4), steps=spec.get("steps", 10 ** 7),
                          lr=spec["lr"], schedule=spec.get("schedule", "constant"),
                          seed=seed, workers=0, net={**({"width": spec["width"]} if spec["width"] != 1 else {}), **spec.get("net", {})},
                          loss={**dict([WARMUP]), **spec["loss"]}, footage="off", precision="fp32",
                          val_every=10 ** 6, ckpt_every=10 ** 6, keep_last=1, log_every=25, time_limit_min=float(m),
                          tensorboard="off", progress=False, out=str(run / "train"))
        train(cfg)
        last = run / "train" / "checkpoints" / "last.pt"
        ck = read_checkpoint(last)
        print(f"{run.name}: {m:g} min at step {ck['step']}", flush=True)
        _kept(run, m).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(last, _kept(run, m))


@torch.no_grad()
def score_ours(path: Path, val_ds) -> dict:
    from epipolar_sfm.losses import disp_to_depth
    from epipolar_sfm.inference import load_checkpoint
    m = load_checkpoint(path, "cpu")
    dn = m.depth_net
    views = lambda b: torch.cat([b["tgt"], *[b["srcs"][:, i] for i in range(dn.n_views - 1)]], 1)
    r = pb.evaluate(lambda b: disp_to_depth(dn(views(b))[0].float()), val_ds, batch_input=True)
    return dict(steps=m.step, **r)


# --------------------------------------------------------------------------------------------------- the peer's code
def train_peer(spec, run: Path, train_root, size, budgets, seed):
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.trainer import ResumableSampler, SeededDataset
    from torch.utils.data import DataLoader
    DispNetS, PoseExpNet, lf, _ = pb._peer()
    todo = [m for m in budgets if not _kept(run, m).is_file()]
    if not todo: return
    train_ds = pb.train_dataset(train_root, size)
    torch.manual_seed(seed)
    disp_net, pose_net = DispNetS(), PoseExpNet(nb_ref_imgs=2, output_exp=False)
    disp_net.init_weights(); pose_net.init_weights(); disp_net.train(); pose_net.train()
    opt = torch.optim.Adam([*disp_net.parameters(), *pose_net.parameters()], lr=spec["lr"], betas=(0.9, 0.999), weight_decay=0)
    step, epoch, pos, elapsed = 0, 0, 0, 0.0
    done = [m for m in budgets if _kept(run, m).is_file()]
    if done:                                               # resume from the last kept budget
        st = torch.load(_kept(run, max(done)), weights_only=False)
        disp_net.load_state_dict(st["disp"]); pose_net.load_state_dict(st["pose"]); opt.load_state_dict(st["opt"])
        step, epoch, pos, elapsed = st["step"], st["epoch"], st["position"], st["elapsed_s"]
    sampler = ResumableSampler(len(train_ds), 4, seed)
    loader = DataLoader(SeededDataset(train_ds), batch_size=4, sampler=sampler, collate_fn=collate_snippets, num_workers=0)
    step_fn = pb._peer_step_fn(disp_net, pose_net, opt, lf, spec["smooth_weight"], "fp32")
    todo = iter(todo); target = next(todo)
    while target is not None:
        sampler.set_epoch(epoch, pos)
        t0 = time.perf_counter()
        for b in loader:
            pos += 1
            if b is not None:
                step_fn(b); step += 1
            if elapsed + time.perf_counter() - t0 >= 60.0 * target:
                elapsed += time.perf_counter() - t0
                _kept(run, target).parent.mkdir(parents=True, exist_ok=True)
                from epipolar_sfm.core import atomic_path
                with atomic_path(_kept(run, target), suffix=".pt") as tmp:
                    torch.save(dict(disp=disp_net.state_dict(), pose=pose_net.state_dict(), opt=opt.state_dict(), step=step,
                                    epoch=epoch, position=pos, elapsed_s=elapsed), tmp)
                print(f"{run.name}: {target:g} min at step {step}", flush=True)
                target = next(todo, None); t0 = time.perf_counter()
                if target is None: break
        else:
            elapsed += time.perf_counter() - t0
            epoch, pos = epoch + 1, 0


@torch.no_grad()
def score_peer(path: Path, val_ds) -> dict:
    DispNetS, _, _, _ = pb._peer()
    st = torch.load(path, weights_only=False)
    d = DispNetS(); d.load_state_dict(st["disp"]); d.eval()
    return dict(steps=int(st["step"]), **pb.evaluate(lambda t: 1 / d(pb._norm(t)).float(), val_ds))


# --------------------------------------------------------------------------------------------------- where the plateau is
SUBSETS = (("moving-car pixels", lambda g, mv: mv), ("nearer than 10 m", lambda g, mv: g < 10),
           ("10 to 30 m", lambda g, mv: (g >= 10) & (g < 30)), ("beyond 30 m", lambda g, mv: g >= 30))


@torch.no_grad()
def error_shares(depth_fn, val_ds, batch_size: int = 8) -> dict:
    """Where a held-out Abs Rel comes from: for each subset of the pixels with true depth (`SUBSETS`: the moving cars of
    the world's `moving` masks, and three depth ranges), its share of those pixels, its own Abs Rel, and its share of
    the score. The pixels and their scaling are the score's own (`pb.scaled_images`: per-image median scaling; the
    score is the mean over an image's pixels, then over the images), so a subset's share of it is the mean over images
    of its pixels' summed error over all the image's pixels, divided by the score; the shares of the three ranges add
    up to 1. `depth_fn` gets the whole batch."""
    per = {k: [] for k, _ in SUBSETS}; scores = []
    for g, p, _, mv in pb.scaled_images(depth_fn, val_ds, batch_size, batch_input=True):
        e = np.abs(g - p) / g
        scores.append(e.mean())
        mv = np.zeros(g.shape, bool) if mv is None else mv
        for k, sel in SUBSETS:
            s = sel(g, mv)
            per[k].append((e[s].sum(), s.sum(), g.size))
    score, out = float(np.mean(scores)), {}
    for k, _ in SUBSETS:
        a = np.array(per[k], dtype=np.float64)
        out[f"held-out, {k}: share of the pixels"] = float(a[:, 1].sum() / a[:, 2].sum())
        out[f"held-out, {k}: Abs Rel"] = float(a[:, 0].sum() / max(a[:, 1].sum(), 1.0))
        out[f"held-out, {k}: share of the score"] = float(np.mean(a[:, 0] / a[:, 2]) / score)
    return out


@torch.no_grad()
def diagnose(ckpt: Path, data: Path, n_batches: int = 10) -> dict:
    """Which side of a trained run limits its depth: the objective (does it prefer the truth?), the depth net or the pose
    net (the loss with each replaced by the truth), fitting (Abs Rel on the training world against the held-out one), or
    batch norm's running statistics (the held-out score with batch statistics instead); and where on the held-out
    world the score comes from (`error_shares`).

    The truth is the rendered depth as unit-mean inverse depth (the depth net's normalisation; sky at 1e-3 before it) and
    the true pose T_{t->s} with its translation in that depth's unit; a predicted depth meets the true pose, and the true
    depth the predicted pose, through each image's median ratio of the two depths. The loss is the run's own
    (`total_loss` with its variant's LossConfig), on every third batch of 4 of the training world without augmentation."""
    from torch.utils.data import DataLoader
    from epipolar_sfm.data import KittiOdometry, SnippetDataset, collate_snippets
    from epipolar_sfm.geometry import pose_vec2mat
    from epipolar_sfm.losses import disp_to_depth, total_loss
    from epipolar_sfm.nets import Nets
    from epipolar_sfm.inference import load_checkpoint
    train_root, test_root, size = worlds(data, 0)
    m = load_checkpoint(ckpt, "cpu")
    cfg, nets = m.variant.loss, Nets(m.depth_net, m.pose_net).eval()
    ds = SnippetDataset(KittiOdometry(train_root), n_frames=3, size=size, augment=False)
    loss, weight = {k: [] for k in ("prediction", "predicted depth, true pose", "true depth, predicted pose", "truth")}, []
    for i, b in enumerate(DataLoader(ds, batch_size=4, shuffle=False, collate_fn=collate_snippets)):
        if i % 3: continue
        if len(loss["truth"]) >= n_batches: break
        disps, poses = nets(b["tgt"], b["srcs"])
        B, S = poses.shape[:2]
        Tp = pose_vec2mat(poses.float().reshape(-1, 6)).reshape(B, S, 4, 4)
        g = b["gt_depth"]; valid = g > 1e-3
        d = torch.where(valid, 1 / g.clamp(min=1e-3), torch.full_like(g, 1e-3))
        s = d.mean((1, 2, 3), keepdim=True); dn = d / s
        Tt = b["gt_T"].clone(); Tt[..., :3, 3] *= s.view(-1, 1, 1)
        Dp, Dt = disp_to_depth(disps[0][0]), 1 / dn
        k = torch.stack([(Dt[j][valid[j]] / Dp[j][valid[j]]).median() for j in range(B)]).view(-1, 1, 1)
        Tt_p = Tt.clone(); Tt_p[..., :3, 3] /= k
        Tp_t = Tp.clone(); Tp_t[..., :3, 3] *= k
        for name, D, T in (("prediction", disps, Tp), ("predicted depth, true pose", disps, Tt_p),
                           ("true depth, predicted pose", [[dn] * 4], Tp_t), ("truth", [[dn] * 4], Tt)):
            terms = total_loss(b["tgt"], b["srcs"], D, T, b["K"], b["E"], b["E_ok"], cfg)[1]
            loss[name].append(float(terms["photo"]))
            if name == "prediction" and "epi_weight" in terms: weight.append(float(terms["epi_weight"]))
    dn_ = m.depth_net
    views = lambda b: torch.cat([b["tgt"], *[b["srcs"][:, i] for i in range(dn_.n_views - 1)]], 1)
    score = lambda root: pb.evaluate(lambda b: disp_to_depth(dn_(views(b))[0].float()), pb.val_dataset(root, size),
                                     batch_input=True)["abs_rel"]
    out = {f"photometric term, {k}": float(np.mean(v)) for k, v in loss.items()}
    if weight: out["epipolar weight exp(|x_s^T E x_t|), mean over pixels, prediction"] = float(np.mean(weight))
    out["Abs Rel, training world"] = score(train_root)
    out["Abs Rel, held-out world"] = score(test_root)
    dn_.train()                                             # batch statistics instead of the running ones
    state = {k: v.clone() for k, v in dn_.state_dict().items()}
    out["Abs Rel, held-out world, batch norm on batch statistics"] = score(test_root)
    dn_.load_state_dict(state); dn_.eval()
    out.update(error_shares(lambda b: disp_to_depth(dn_(views(b))[0].float()), pb.val_dataset(test_root, size)))
    for k, v in out.items(): print(f"{k:58s} {v:.4f}")
    return out


# --------------------------------------------------------------------------------------------------- runs, scores
def run_row(name: str, a) -> Path:
    spec = ROWS[name]
    run = Path(a.runs) / f"{name}-s{a.seed}"
    run.mkdir(parents=True, exist_ok=True)
    train_root, test_root, size = worlds(Path(a.data), 0, spec.get("frames", 1), spec.get("size"))
    budgets = [m for m in a.budgets if m <= a.minutes]
    (train_ours if spec["kind"] == "ours" else train_peer)(spec, run, train_root, size, budgets, a.seed)
    val_ds = pb.val_dataset(test_root, size)
    scores_path = run / "scores.json"
    scores = json.loads(scores_path.read_text()) if scores_path.is_file() else {}
    for m in budgets:
        if f"{m:g}" in scores: continue
        r = (score_ours if spec["kind"] == "ours" else score_peer)(_kept(run, m), val_ds)
        scores[f"{m:g}"] = r
        print(f"{name} seed {a.seed} at {m:g} min ({r['steps']} steps): abs_rel {r['abs_rel']:.4f} rmse {r['rmse']:.3f} "
              f"a1 {r['a1']:.3f} cv {r['depth_cv']:.3f}", flush=True)
        from epipolar_sfm.core import atomic_write_text
        atomic_write_text(scores_path, json.dumps(scores, indent=1) + "\n")
    inv_path = run / "invocations.json"
    invs = json.loads(inv_path.read_text()) if inv_path.is_file() else []
    from datetime import datetime, timezone
    from epipolar_sfm.studies.provenance import machine_info
    from epipolar_sfm.core import atomic_write_text
    m = machine_info()
    invs.append(dict(date=datetime.now(timezone.utc).isoformat(timespec="seconds"), commit=m["commit"], cpu=m["cpu"],
                     threads=1, parallel=a.alongside, cores=m["cores"], seconds=time.time() - a.t0,
                     argv=" ".join(["python", "bench/time_to_accuracy.py", "--rows", name, "--minutes", f"{a.minutes:g}",
                                    "--seed", str(a.seed)])))
    atomic_write_text(inv_path, json.dumps(invs, indent=1) + "\n")
    if not (Path(a.runs) / "constant.json").is_file():
        from epipolar_sfm.core import atomic_write_text
        atomic_write_text(Path(a.runs) / "constant.json", json.dumps(pb.evaluate(None, val_ds), indent=1) + "\n")
    return run


def table(a):
    import pandas as pd
    from epipolar_sfm.core import atomic_path, atomic_write_text
    rows = []
    for p in sorted(Path(a.runs).glob("*/scores.json")):
        name, seed = p.parent.name.rsplit("-s", 1)
        if name not in ROWS: continue
        for m, r in json.loads(p.read_text()).items():
            rows.append(dict(row=name, kind=ROWS[name]["kind"], seed=int(seed), minutes=float(m), **r))
    have = {(r["row"], r["seed"]) for r in rows}
    old_csv = None if a.results is None else Path(a.results) / "curve.csv"
    if old_csv is not None and old_csv.is_file():          # runs no longer on disk keep their committed scores
        kept = pd.read_csv(old_csv)
        kept = kept[[(r, int(s)) not in have and r in ROWS for r, s in zip(kept.row, kept.seed)]]
        rows += kept.to_dict("records")
    if not rows: sys.exit(f"no scores.json under {a.runs}" + ("" if old_csv is None else f" and no {old_csv}"))
    df = pd.DataFrame(rows).sort_values(["kind", "row", "minutes", "seed"])
    old_meta = json.loads((Path(a.results) / "meta.json").read_text()) if a.results and (Path(a.results) / "meta.json").is_file() else {}
    const_json = Path(a.runs) / "constant.json"
    const = json.loads(const_json.read_text())["abs_rel"] if const_json.is_file() else old_meta.get("constant_abs_rel")
    if const is None: sys.exit(f"{const_json}: missing (written by any run of this bench)")
    g = df.groupby(["row", "minutes"]).agg(abs_rel=("abs_rel", "mean"), sd=("abs_rel", "std"), n=("seed", "count"),
                                           steps=("steps", "mean")).reset_index()
    mins = sorted(df.minutes.unique())
    cell = lambda r: "" if r is None else (f"{r.abs_rel:.3f}" + (f" ± {r.sd:.3f} ({r.n})" if r.n > 1 else "") + f" · {r.steps:.0f}")
    order = [k for k in ROWS if k in set(df.row)]
    lines = ["| row | " + " | ".join(f"{m:g} min" for m in mins) + " |", "|---|" + "---|" * len(mins)]
    for k in order:
        sub = g[g.row == k].set_index("minutes")
        lines.append(f"| {ROWS[k]['label']} | " + " | ".join(cell(sub.loc[m]) if m in sub.index else "" for m in mins) + " |")
    # our row is fixed before the runs: the demo's configuration (`final-w0.5`); beside it the same recipe with our
    # `sfmlearner` (`sfmlearner-w0.5`): the difference of the two is what the paper's terms add at that recipe, and the
    # ratio of our row to the peer's code is the rest (the recipe: width, lr, warm-up, the trainer)
    ratio, terms = [], []
    from epipolar_sfm.studies.stats import t_quantile
    for m in mins:
        at = lambda k: g[(g.minutes == m) & (g.row == k)]
        ours, peer = at(OUR_ROW), at("peer")
        ratio.append(f"{float(ours.abs_rel.iloc[0]) / float(peer.abs_rel.iloc[0]):.2f}x" if len(ours) and len(peer) else "")
        ra = df[(df.minutes == m) & (df.row == OUR_ROW)].set_index("seed").abs_rel
        rb = df[(df.minutes == m) & (df.row == SAME_RECIPE)].set_index("seed").abs_rel
        d = np.array([ra[s_] - rb[s_] for s_ in sorted(set(ra.index) & set(rb.index))], float)
        if len(d) > 1:
            half = t_quantile(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
            terms.append(f"{d.mean():+.3f} [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}] ({len(d)})")
        else: terms.append(f"{d.mean():+.3f} (1)" if len(d) else "")
    lines.append(f"| **ours (`{OUR_ROW}`, the demo's configuration, fixed before the runs) / the peer's code** | " + " | ".join(ratio) + " |")
    lines.append(f"| **the paper's terms: `{OUR_ROW}` − `{SAME_RECIPE}`** (the same recipe; paired by seed, 95% t-interval, seeds) | "
                 + " | ".join(terms) + " |")
    md = (f"Held-out Abs Rel (mean ± sd over seeds, their number in brackets · steps trained) after each budget of training "
          f"on one thread; the demo's world (208x64, batch 4); constant depth: {const:.3f}.\n\n" + "\n".join(lines) + "\n")
    print(md)
    if a.results is None: return
    res = Path(a.results); res.mkdir(parents=True, exist_ok=True)
    with atomic_path(res / "curve.csv", suffix=".csv") as tmp: df.to_csv(tmp, index=False)
    atomic_write_text(res / "table.md", md)
    import matplotlib; matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(11.5, max(4.4, 0.19 * len(order) + 1.2)))   # room for one legend line a row
    colours = plt.cm.tab20(np.linspace(0, 1, 20))          # one colour a row for 20 rows, then again with other markers
    for i, k in enumerate(order):
        sub = g[g.row == k]
        key = k in (OUR_ROW, SAME_RECIPE, "peer")          # the fixed comparison drawn bold, the explored rows faint
        ax.plot(sub.minutes, sub.abs_rel, ("o-" if i < 20 else "^-") if ROWS[k]["kind"] == "ours" else "s--", label=ROWS[k]["label"],
                color="black" if k == "peer" else "tab:red" if k == OUR_ROW else "tab:blue" if k == SAME_RECIPE
                else colours[(2 * i) % 20 + (2 * i) // 20], lw=2.4 if key else 0.9, alpha=1.0 if key else 0.45,
                zorder=3 if key else 2, ms=6 if key else 3)
        pts = df[df.row == k]
        ax.scatter(pts.minutes, pts.abs_rel, s=8, color=ax.lines[-1].get_color(), alpha=0.5)
    pm = g[g.row == "peer"]
    if len(pm): ax.plot(pm.minutes, 0.8 * pm.abs_rel, color="black", lw=1, ls=":", label="0.8x the peer's code (the target)")
    ax.axhline(const, color="grey", lw=1, ls=":", label="constant depth")
    ax.set_xscale("log"); ax.minorticks_off(); ax.set_xticks(mins); ax.set_xticklabels([f"{m:g}" for m in mins])
    low = min(df.abs_rel.min(), const, 0.8 * pm.abs_rel.min() if len(pm) else 1.0)
    ax.set_ylim(0.9 * low, 1.05 * max(df.abs_rel.max(), const))
    ax.set_xlabel("minutes of training, one thread"); ax.set_ylabel("held-out Abs Rel"); ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False); fig.tight_layout()
    with atomic_path(res / "time_to_accuracy.png", suffix=".png") as tmp: fig.savefig(tmp, dpi=130)
    invs = [i for p in Path(a.runs).glob("*/invocations.json") for i in json.loads(p.read_text())]
    seen = {(i["argv"], i["date"]) for i in invs}
    invs = sorted(invs + [i for i in old_meta.get("invocations", []) if (i["argv"], i["date"]) not in seen
                          and any(f"--rows {r} " in i["argv"] + " " for r in set(df.row))], key=lambda i: i["date"])
    meta = dict(kind="time-to-accuracy", rows={k: ROWS[k] for k in order}, budgets=[float(m) for m in mins],
                world="the demo's (cli.DEMO_PRESET, world seed 0)", constant_abs_rel=const,
                command=" && ".join(sorted({i["argv"] for i in invs})) + f" && python bench/time_to_accuracy.py --table --results {res.as_posix()}",
                invocations=invs, minutes=sum(i["seconds"] for i in invs) / 60)
    atomic_write_text(res / "meta.json", json.dumps(meta, indent=1) + "\n")
    print(f"wrote {res / 'curve.csv'}, {res / 'table.md'}, {res / 'time_to_accuracy.png'}, {res / 'meta.json'}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", nargs="+", default=["peer", "final"], choices=list(ROWS))
    p.add_argument("--minutes", type=float, default=40.0, help="train every row this long (the budgets up to it are kept)")
    p.add_argument("--budgets", type=float, nargs="+", default=BUDGETS)
    p.add_argument("--seed", type=int, default=0, help="seed of the weights, the data order and the augmentation")
    p.add_argument("--data", default="runs/time-to-accuracy/data", help="where the demo's worlds are rendered")
    p.add_argument("--runs", default="runs/time-to-accuracy")
    p.add_argument("--alongside", type=int, default=2, help="runs sharing the machine at a time (for the record in meta.json)")
    p.add_argument("--diagnose", nargs="+", default=None, metavar="CKPT",
                   help="only: where each kept checkpoint's depth is limited (the objective, the depth net, the pose net, "
                        "fitting) and where the held-out score comes from; with --results, diagnosis.json there (the entries of "
                        "checkpoints not given again stay)")
    p.add_argument("--table", action="store_true", help="only the table and figure from the runs' scores")
    p.add_argument("--results", default=None, help="with --table: write curve.csv, table.md, the figure and meta.json here")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    if a.table: return table(a)
    if a.diagnose:
        out = {}
        for ck in a.diagnose:
            ck = Path(ck)
            label = f"{ck.parent.parent.name} at {ck.stem.removeprefix('min-')} min" if ck.parent.name == "kept" else str(ck)
            print(f"== {label}"); out[label] = diagnose(ck, Path(a.data))
        if a.results:
            from epipolar_sfm.core import atomic_write_text
            Path(a.results).mkdir(parents=True, exist_ok=True)
            cmd = "python bench/time_to_accuracy.py --diagnose " + " ".join(a.diagnose) + f" --results {a.results}"
            old = Path(a.results) / "diagnosis.json"          # the checkpoints diagnosed before keep their entries
            old = json.loads(old.read_text()) if old.is_file() else dict(command="", runs={})
            kept = {k: v for k, v in old["runs"].items() if k not in out}
            if kept: cmd = old["command"] + " && " + cmd
            atomic_write_text(Path(a.results) / "diagnosis.json", json.dumps(dict(command=cmd, runs={**kept, **out}), indent=1) + "\n")
        return out
    t0 = time.time()
    for name in a.rows:
        a.t0 = time.time(); run_row(name, a)
    print(f"done in {(time.time() - t0) / 60:.1f} min")


if __name__ == "__main__":
    main()
