"""The SfMLearner baseline checked against the peer's own code: SfmLearner-Pytorch's training step
(ClementPinard, commit 59689e6, MIT; `shared/peers/sfmlearner_pytorch`, imported from there, nothing copied) and this
package's `sfmlearner` variant, trained on the same benchmark world with the same data (our `SnippetDataset`, same
sampler, seeds and augmentation: every step sees the same batch in both), for the same number of steps, then
evaluated the same way on the held-out world, beside a constant-depth prediction.

    python bench/peer_baseline.py --data runs/acc/world --val runs/acc/val --steps 800 --runs runs/peer \\
        --out runs/peer/table.json                       # peer + ours + constant, then the table
    python bench/peer_baseline.py ... --only peer        # one model (results are kept per run: rerun to fill the rest)
    python bench/peer_baseline.py ... --only ours --tag smooth0.1 --loss '{"lambda_smooth": 0.1}'   # one change
    python bench/peer_baseline.py ... --check-pose       # the pose convention: peer's inverse_warp vs our T_{t->s}
    python bench/peer_baseline.py ... --minutes 5 --runs runs/peer-5min   # one wall-clock budget: every row trains
                                                         # 5 minutes (as many steps as it gets), then the table
    python bench/peer_baseline.py ... --only ours --variant final --net '{"width": 0.25}' --tag final_w0.25
                                                         # any variant (2- and 3-view depth nets see the previous
                                                         # frames, as eval-depth does) at any width

The peer's step, as its train.py runs it with its defaults (`-p 1 -m 0 -s 0.1`, Adam 2e-4, betas 0.9/0.999, no weight
decay, zeros padding, euler): images normalised to [-1, 1] ((x - 0.5) / 0.5, its `Normalize(0.5, 0.5)`; the
photometric loss is taken on the normalised images, as there), DispNetS (alpha 10, beta 0.01, xavier init), depth =
1 / disp at 4 scales, PoseExpNet(nb_ref_imgs=2, output_exp=False), `photometric_reconstruction_loss` (per-scale: the
images are area-downsampled; diff times the valid mask, averaged over all pixels) + 0.1 x `smooth_loss(depth)` (its
train.py smooths the depth, not the disparity, with weight 1/2.3 per scale). The networks run under bf16 autocast when
that is measured faster (a 3-step probe), the loss in float32 (its geometry in bf16 would round pixel positions).

Evaluation (both models and the constant): the 38 snippets of the held-out world at the training size, the depth of
the target, per-image median scaling over the pixels with true depth > 1e-3 (no cap: the trainer's `validate`
protocol, `depth_metrics.scale_depth`), `depth_metrics.compute_depth_errors` per image, averaged over images.
`depth_cv` is the mean over images of the predicted depth's std / mean: 0 for a constant map (the collapse); `disp_mean` the mean predicted 1 / depth
(0.01 = the sigmoid saturated at DispNet's beta, 10.01 at alpha + beta).

Each run writes `<runs>/<name>/result.json` (metrics, steps, wall time, curve of validations every --val-every steps);
a finished run is not trained again. The table is printed from every result.json found and written to --out.
Run one training at a time: the machine is shared (torch threads default 1).

Measured (a synthetic training world of 2 x 120 frames, `epipolar-sfm synth`, and a held-out one of 38 snippets,
64x208, batch 4, seed 0, width 1, bf16 nets, 1 thread on a loaded 2-core machine; times are wall, noisy):

    row                                              AbsRel   RMSE    a1   depth_cv steps wall s
    SfmLearner-Pytorch code                          0.2022  14.99  0.657  0.597    800    622
    epipolar_sfm sfmlearner variant                  0.5259  21.09  0.279  0.000    800    917
    ... [smooth0.25]   --loss '{"lambda_smooth": 0.25}'   0.5259 (collapsed by step 354)   400    458
    ... [smooth0.005]  --loss '{"lambda_smooth": 0.005}'  0.2885  20.92  0.577  2.813    400    398
    constant depth                                   0.5259  21.09  0.279  0.000      0      0

One budget (`--minutes 8 --precision fp32`, the claims study's world 0: training world-0-train, scored on
world-0-test, 1 thread each, two runs at a time on a 2.0 GHz 2-core Xeon; seed 0):

    row                                              AbsRel   RMSE    a1   depth_cv steps wall s
    SfmLearner-Pytorch code (width 1, lr 2e-4)       0.2986  17.00  0.506  0.433    299    481
    ours final, width 0.25, lr 1e-3, --loss '{"reg_warmup_steps": 300}'
                                                     0.2750  11.33  0.619  1.006    537    487
    ours final, width 1, lr 1e-3, warm-up 70         0.3044  11.81  0.575  1.466    163    505
    ours sfmlearner, width 1, lr 1e-3, smooth 0.005  0.3142  31.65  0.544  3.834    252    507
    constant depth                                   0.5676  20.36  0.301  0.000      0      0

--check-pose: the true pose gt_T (T_{t->s}) through the peer's inverse_warp gives the same image as ours (|peer - ours|
0.00000) and the lowest L1 (0.0253, vs 0.0984 with the inverse pose, 0.0842 with none): the conventions agree.

Why our variant collapses: its depth ends at disp = 10.01 everywhere (DispNet's alpha + beta, the sigmoid saturated:
depth 0.0999 m, a constant, so no gradient is left). The variant's smoothness (second order on the DISPARITY, weight
0.5, 1/2^l; the TF original's) dwarfs the photometric term for the depth net: at initialisation the gradient norm over
the depth-net parameters is 106 for 0.5 x smoothness against 0.011 for the photometric term (0.24 with the true motion
at the predicted scale), a ratio of 450-9400; the peer's 0.1 x smoothness of the DEPTH has 0.44 against 0.008-0.12
(ratio 4-55). Adam normalises the update's scale, so halving the weight (0.25) changes nothing: the smoothness still
sets the direction and flattens the map by saturating the sigmoid before the pose net has learned a translation.
A weight that puts the ratio near the peer's (0.005) learns (val Abs Rel 0.43 / 0.29 / 0.29 at steps 100 / 200 /
400; the peer: 0.40 / 0.31 / 0.26), but noisily (0.41 at step 236) and with a few very far pixels (depth_cv 2.8, RMSE
no better than the constant's): weights between 0.005 and 0.25, and 800 steps, were not tried (CPU budget).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

HERE = Path(__file__).resolve().parent
PEER = Path(os.environ.get("EPIPOLAR_SFM_SHARED", HERE.parent.parent / "shared")) / "peers" / "sfmlearner_pytorch"


def _peer():
    "The peer's modules, imported from shared/peers (its own files, unmodified)."
    if not (PEER / "loss_functions.py").is_file(): sys.exit(f"peer code not found: {PEER}")
    if str(PEER) not in sys.path: sys.path.insert(0, str(PEER))
    import inverse_warp as iw
    import loss_functions as lf
    from models import DispNetS, PoseExpNet
    return DispNetS, PoseExpNet, lf, iw


# --------------------------------------------------------------------------------------------------- data, evaluation
def train_dataset(root, size, augment=True):
    from epipolar_sfm.data import KittiOdometry, SnippetDataset
    return SnippetDataset(KittiOdometry(root), n_frames=3, size=size, augment=augment)


def val_dataset(root, size):
    from epipolar_sfm.data import KittiOdometry, SnippetDataset
    return SnippetDataset(KittiOdometry(root), n_frames=3, size=size, cache=None, augment=False)


@torch.no_grad()
def scaled_images(depth_fn, val_ds, batch_size=8, batch_input: bool = False):
    """The scoring protocol, one held-out image at a time: yields (true depth, predicted depth after per-image median
    scaling, both float64 over the pixels with true depth; the unscaled prediction (1, H, W) tensor; the image's
    `moving` mask over those pixels, or None). Images with fewer than 10 such pixels are left out. `depth_fn` as in
    `evaluate`."""
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.depth_metrics import scale_depth
    for b in DataLoader(val_ds, batch_size=batch_size, shuffle=False, collate_fn=collate_snippets, num_workers=0):
        D = torch.ones_like(b["gt_depth"]) if depth_fn is None else depth_fn(b if batch_input else b["tgt"]).float()
        mvs = b["moving"] if "moving" in b else [None] * len(D)
        for g, p, mv in zip(b["gt_depth"], D, mvs):
            s = scale_depth(g.double().numpy(), p.double().numpy(), max_depth=None, clip=False, min_pixels=10)
            if s is None: continue
            yield s.gt_valid, s.pred_valid, p, None if mv is None else mv.numpy()[s.valid]


@torch.no_grad()
def evaluate(depth_fn, val_ds, batch_size=8, batch_input: bool = False) -> dict:
    """Depth metrics of `depth_fn(tgt (B,3,H,W) in [0,1]) -> depth (B,1,H,W)` on `val_ds` (None: constant depth);
    with `batch_input`, `depth_fn` gets the whole batch (for depth nets that also see the source frames)."""
    from epipolar_sfm.depth_metrics import compute_depth_errors
    rows, cvs, disps = [], [], []
    for g, p, p_full, _ in scaled_images(depth_fn, val_ds, batch_size, batch_input):
        cvs.append(float(p_full.std() / p_full.mean())); disps.append(float((1 / p_full).mean()))
        rows.append(compute_depth_errors(g, p))
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out.update(n_images=len(rows), depth_cv=float(np.mean(cvs)), disp_mean=float(np.mean(disps)))
    return out


# --------------------------------------------------------------------------------------------------- the peer's step
def _norm(x): return (x - 0.5) / 0.5        # the peer's custom_transforms.Normalize(mean=0.5, std=0.5)


def _peer_step_fn(disp_net, pose_net, opt, lf, smooth_w, precision):
    ac = (lambda: torch.autocast("cpu", torch.bfloat16)) if precision == "bf16" else contextlib.nullcontext

    def step(b):
        tgt = _norm(b["tgt"]); refs = [_norm(s) for s in b["srcs"].unbind(1)]
        with ac():
            disps = disp_net(tgt)
            _, pose = pose_net(tgt, refs)
        depth = [1 / d.float() for d in disps]
        pose = pose.float()
        l1, _, _ = lf.photometric_reconstruction_loss(tgt, refs, b["K"], depth, None, pose, "euler", "zeros")
        l3 = lf.smooth_loss(depth)
        loss = l1 + smooth_w * l3
        opt.zero_grad(); loss.backward(); opt.step()
        return dict(loss=loss.item(), photo=l1.item(), smooth=l3.item(), disp_mean=disps[0].float().mean().item(),
                    disp_cv=(disps[0].float().std((2, 3)) / disps[0].float().mean((2, 3))).mean().item(),
                    t_norm=pose[..., :3].norm(dim=-1).mean().item())
    return step


def train_peer(a, run: Path) -> dict:
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.trainer import ResumableSampler, SeededDataset
    DispNetS, PoseExpNet, lf, _ = _peer()
    size = tuple(a.size)
    train_ds, val_ds = train_dataset(a.data, size), val_dataset(a.val, size)
    torch.manual_seed(a.seed)
    disp_net, pose_net = DispNetS(), PoseExpNet(nb_ref_imgs=2, output_exp=False)
    disp_net.init_weights(); pose_net.init_weights(); disp_net.train(); pose_net.train()
    opt = torch.optim.Adam([*disp_net.parameters(), *pose_net.parameters()], lr=a.lr, betas=(0.9, 0.999), weight_decay=0)
    sampler = ResumableSampler(len(train_ds), a.batch, a.seed)
    loader = DataLoader(SeededDataset(train_ds), batch_size=a.batch, sampler=sampler, collate_fn=collate_snippets, num_workers=0)
    precision = a.precision
    if precision == "auto":                        # 3 steps each on a copy of the nets: bf16 only if it runs and is faster
        import copy
        b = next(iter(loader))
        times = {}
        for prec in ("fp32", "bf16"):
            d2, p2 = copy.deepcopy(disp_net), copy.deepcopy(pose_net)
            o2 = torch.optim.Adam([*d2.parameters(), *p2.parameters()], lr=a.lr)
            st = _peer_step_fn(d2, p2, o2, lf, a.smooth_weight, prec)
            try:
                st(b); t0 = time.perf_counter()
                for _ in range(2): st(b)
                times[prec] = (time.perf_counter() - t0) / 2
            except Exception as e:
                print(f"peer under {prec}: {type(e).__name__}: {e}"); times[prec] = float("inf")
        precision = "bf16" if times["bf16"] < times["fp32"] else "fp32"
        print(f"peer step probe: fp32 {times['fp32']:.2f} s, bf16 {times['bf16']:.2f} s -> {precision}", flush=True)
    step_fn = _peer_step_fn(disp_net, pose_net, opt, lf, a.smooth_weight, precision)
    peer_depth = lambda t: 1 / disp_net(_norm(t)).float()

    def val():
        disp_net.eval()
        r = evaluate(peer_depth, val_ds)
        disp_net.train()
        return r

    curve, log, step, epoch, t0 = [], [], 0, 0, time.time()
    budget = None if a.minutes is None else 60.0 * a.minutes
    out_of_time = lambda: budget is not None and time.time() - t0 >= budget
    while step < a.steps and not out_of_time():
        sampler.set_epoch(epoch, 0)
        for b in loader:
            if b is None: continue
            s = step_fn(b); step += 1
            if step % a.log_every == 0 or step == 1:
                log.append(dict(step=step, **s))
                print(f"peer step {step}: " + ", ".join(f"{k} {v:.4g}" for k, v in s.items()), flush=True)
            if step % a.val_every == 0 and step < a.steps:
                r = val(); curve.append(dict(step=step, abs_rel=r["abs_rel"], depth_cv=r["depth_cv"]))
                print(f"peer step {step}: val abs_rel {r['abs_rel']:.4f} depth_cv {r['depth_cv']:.3f}", flush=True)
            if step >= a.steps or out_of_time(): break
        epoch += 1
    wall = time.time() - t0
    res = val()
    curve.append(dict(step=step, abs_rel=res["abs_rel"], depth_cv=res["depth_cv"]))
    torch.save(dict(disp=disp_net.state_dict(), pose=pose_net.state_dict(), step=step), run / "peer.pt")
    return dict(name="SfmLearner-Pytorch code", kind="peer", steps=step, wall_s=wall, precision=precision,
                smooth_weight=a.smooth_weight, lr=a.lr, metrics=res, curve=curve, train_log=log)


# --------------------------------------------------------------------------------------------------- our variant
def train_ours(a, run: Path) -> dict:
    from epipolar_sfm.losses import disp_to_depth
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.checkpoints import read_checkpoint
    from epipolar_sfm.trainer import read_log, train
    net = {"width": 1.0, **json.loads(a.net)}; loss = json.loads(a.loss)      # --net may set the width
    cfg = TrainConfig(data=a.data, val_data=a.val, val_max=64, variant=a.variant, size=tuple(a.size), batch_size=a.batch,
                      steps=a.steps, lr=a.lr, warmup_steps=a.warmup, seed=a.seed, workers=0, net=net, loss=loss,
                      precision=a.precision, val_every=a.val_every, ckpt_every=10 ** 6, log_every=a.log_every,
                      time_limit_min=a.minutes,
                      tensorboard="off", progress=False, out=str(run / "train"))
    t0 = time.time()
    _, nets = train(cfg, return_nets=True)
    wall = time.time() - t0
    steps_done = int(read_checkpoint(run / "train" / "checkpoints" / "last.pt")["step"])
    dn = nets.depth_net.eval()
    # a k-view depth net sees the target, then the previous frame(s) (the snippet's sources in order), as eval-depth does
    views = lambda b: torch.cat([b["tgt"], *[b["srcs"][:, i] for i in range(dn.n_views - 1)]], 1)
    res = evaluate(lambda b: disp_to_depth(dn(views(b))[0].float()), val_dataset(a.val, tuple(a.size)), batch_input=True)
    lg = read_log(run / "train")
    curve = [dict(step=int(r.step), abs_rel=float(r.val_abs_rel)) for r in lg[lg.kind == "val"].itertuples()]
    tr = lg[lg.kind == "train"]
    train_log = [dict(step=int(r.step), loss=float(r.total), photo=float(r.photo), smooth=float(r.smooth))
                 for r in tr.itertuples()]
    for r in train_log[:: max(1, len(train_log) // 8)]:
        print(f"ours step {r['step']}: loss {r['loss']:.4g} photo {r['photo']:.4g} smooth {r['smooth']:.4g}")
    return dict(name=f"epipolar_sfm {a.variant} variant" + (f" [{a.tag}]" if a.tag else ""), kind="ours", steps=steps_done,
                wall_s=wall, variant=a.variant, net_overrides=net, loss_overrides=loss, warmup_steps=a.warmup, lr=a.lr,
                precision=a.precision, metrics=res, curve=curve, train_log=train_log)


# --------------------------------------------------------------------------------------------------- pose convention
@torch.no_grad()
def check_pose(a) -> dict:
    """Warp the sources of augmented training snippets with the TRUE depth and the TRUE pose `gt_T` (T_{t->s}, our
    X_s = R X_t + t) through the peer's `inverse_warp` (pose as its 6-vector) and through ours; photometric error on
    static pixels with depth, against the inverted pose and no motion."""
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.geometry import inverse_warp, invert_pose, mat2pose_vec
    _, _, _, iw = _peer()
    ds = train_dataset(a.data, tuple(a.size))
    torch.manual_seed(0)
    b = next(iter(DataLoader(ds, batch_size=8, shuffle=True, collate_fn=collate_snippets)))
    D = b["gt_depth"].clamp(min=1e-3)
    m = (b["gt_depth"] > 1e-3) & ~b["moving"]
    out = {}
    for name, T in (("gt_T (T_t->s)", lambda T: T), ("inverse of gt_T", invert_pose), ("identity", lambda T: torch.eye(4).expand_as(T).clone())):
        errs, ours, diff = [], [], []
        for s in range(b["srcs"].shape[1]):
            Ts = T(b["gt_T"][:, s])
            w_peer, v_peer = iw.inverse_warp(b["srcs"][:, s], D[:, 0], mat2pose_vec(Ts), b["K"])
            w_ours, v_ours = inverse_warp(b["srcs"][:, s], D, Ts, b["K"])
            mm = m & v_peer[:, None] & v_ours
            e = lambda w: float(((w - b["tgt"]).abs().mean(1, keepdim=True) * mm).sum() / mm.sum().clamp(min=1))
            errs.append(e(w_peer)); ours.append(e(w_ours))
            diff.append(float(((w_peer - w_ours).abs().mean(1, keepdim=True) * mm).sum() / mm.sum().clamp(min=1)))
        out[name] = dict(peer_photo=float(np.mean(errs)), ours_photo=float(np.mean(ours)), peer_vs_ours=float(np.mean(diff)))
        print(f"{name:18s} peer inverse_warp L1 {out[name]['peer_photo']:.4f}   ours {out[name]['ours_photo']:.4f}   "
              f"|peer - ours| {out[name]['peer_vs_ours']:.5f}")
    return out


# --------------------------------------------------------------------------------------------------- table
def table(runs: Path, out: Path | None):
    rows = []
    for p in sorted(runs.glob("*/result.json")):
        r = json.loads(p.read_text()); r["run"] = p.parent.name; rows.append(r)
    order = {"peer": 0, "ours": 1, "const": 2}
    rows.sort(key=lambda r: (order.get(r["kind"], 9), r["run"]))
    hdr = f"{'row':58s} {'AbsRel':>7s} {'RMSE':>7s} {'a1':>6s} {'cv':>6s} {'steps':>6s} {'wall s':>7s}"
    print(hdr); print("-" * len(hdr))
    for r in rows:
        m = r["metrics"]
        print(f"{r['name'][:58]:58s} {m['abs_rel']:7.4f} {m['rmse']:7.3f} {m['a1']:6.3f} {m['depth_cv']:6.3f} "
              f"{r.get('steps', 0):6d} {r.get('wall_s', 0):7.0f}")
    if out is not None:
        from epipolar_sfm.core import atomic_write_text
        slim = [{k: v for k, v in r.items() if k != "train_log"} for r in rows]
        atomic_write_text(out, json.dumps(dict(rows=slim), indent=1) + "\n")
        print(f"wrote {out}")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="runs/synthetic-cpu-claims/data/world-0-train",
                   help="training world (odometry layout with its five-point cache; default: the claims study's)")
    p.add_argument("--val", default="runs/synthetic-cpu-claims/data/world-0-test", help="held-out world (with depth/)")
    p.add_argument("--runs", default="runs/peer", help="a folder of runs (one sub-folder per model)")
    p.add_argument("--out", default=None, help="write the table as JSON here")
    p.add_argument("--only", choices=["peer", "ours", "const", "table"], default=None, help="do just this one")
    p.add_argument("--check-pose", action="store_true", help="only the pose-convention check")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default 800; with --minutes: no step limit)")
    p.add_argument("--minutes", type=float, default=None,
                   help="one wall-clock budget: every run trains this many minutes (peer: its loop; ours: time_limit_min)")
    p.add_argument("--size", type=int, nargs=2, default=(64, 208))
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--val-every", type=int, default=200)
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--smooth-weight", type=float, default=0.1, help="peer: its -s (train.py default 0.1)")
    p.add_argument("--variant", default="sfmlearner", help="ours: the variant")
    p.add_argument("--net", default="{}", help="ours: NetConfig overrides as JSON (width defaults to 1)")
    p.add_argument("--loss", default="{}", help="ours: LossConfig overrides as JSON")
    p.add_argument("--warmup", type=int, default=0, help="ours: TrainConfig.warmup_steps")
    p.add_argument("--tag", default="", help="a name for this run (its folder: <kind>[_<tag>])")
    a = p.parse_args(argv)
    if a.steps is None: a.steps = 10 ** 9 if a.minutes is not None else 800
    torch.set_num_threads(a.threads)
    runs = Path(a.runs); runs.mkdir(parents=True, exist_ok=True)
    if a.check_pose:
        r = check_pose(a)
        if a.out:
            from epipolar_sfm.core import atomic_write_text
            atomic_write_text(a.out, json.dumps(r, indent=1) + "\n")
        return
    todo = {"peer": train_peer, "ours": train_ours, "const": None}
    kinds = list(todo) if a.only is None else ([] if a.only == "table" else [a.only])
    for kind in kinds:
        run = runs / (kind + (f"_{a.tag}" if a.tag else ""))
        if (run / "result.json").is_file():
            print(f"{run}: done already"); continue
        run.mkdir(parents=True, exist_ok=True)
        print(f"== {run}", flush=True)
        if kind == "const":
            res = dict(name="constant depth", kind="const", steps=0, wall_s=0.0,
                       metrics=evaluate(None, val_dataset(a.val, tuple(a.size))))
        else:
            res = todo[kind](a, run)
        res.update(run_args=vars(a), threads=a.threads)
        from epipolar_sfm.core import atomic_write_text
        atomic_write_text(run / "result.json", json.dumps(res, indent=1, default=str) + "\n")
        m = res["metrics"]
        print(f"{res['name']}: abs_rel {m['abs_rel']:.4f} rmse {m['rmse']:.3f} a1 {m['a1']:.3f} cv {m['depth_cv']:.3f} "
              f"({res['steps']} steps, {res['wall_s']:.0f} s)", flush=True)
    table(runs, Path(a.out) if a.out else None)


if __name__ == "__main__":
    main()
