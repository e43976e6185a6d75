"""What the epipolar weight of paper eq. 6 sends to the networks: the gradient norms of the photometric term over the
pose net's and the depth net's parameters with the weight (a) as in training, (b) set to 1 (`epipolar=False`) and
(c) as in training but detached (`detach_weight=True`), and the differences: a - b is the part the weight adds,
a - c the part that flows through the weight itself (the photometric error times the gradient of exp(s |r|)), c - b
the reweighting of the pixels. Beside them, the residual |x_s^T E x_t| of the warp's correspondences (mean, on the
static and on the moving pixels), the mean weight, the predicted pose against the five-point pose, and the cosine
between the through-the-weight gradient and the gradient of the pose's distance from the five-point pose
(`losses.pose_prior_loss`), both on the pose vectors: positive means descending the weighted loss turns the predicted
pose toward the five-point pose. Measured at the initial weights and after training, on a few fixed batches.

    python bench/epipolar_gradient.py                          # renders a world, trains `final` 300 steps, measures
    python bench/epipolar_gradient.py --ckpt runs/epipolar-gradient/final-s0 --data runs/epipolar-gradient/world-0-train

The default trains `final` as the CPU presets do (208x64, width 0.25, Adam 1e-3, batch 4, 1 thread) on a synthetic
world of one 60-frame sequence with moving cars, in runs/epipolar-gradient/, and writes
results/epipolar-gradient/gradient.json and meta.json (nbs/17_losses renders the table).

Measured (the default command, seed 0, 2.4 minutes on a 2-core AMD EPYC, 1 thread; after 300 steps): at the paper's
scale the weight adds 0.0052 to the photometric term's gradient norm of 0.364 on the pose net (1.4%) and 0.16% on the
depth net; 0.0050 of it flows through the weight, 0.0004 is reweighting; the cosine of the part through the weight with
the way toward the five-point pose is +0.25; mean |r| 9.5e-4 (moving pixels 4.4e-4, static 9.6e-4), mean weight
1.00095. With epipolar_scale 10 / 100 / 1000 on the same networks the added part is 0.15 / 1.66 / 107 times the
photometric gradient on the pose net.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

SIZE = (64, 208)


def _norm(gs) -> float:
    return float(torch.sqrt(sum((g.double() ** 2).sum() for g in gs if g is not None)))


def _diff(ga, gb) -> list:
    return [None if a is None else (a - (b if b is not None else 0)) for a, b in zip(ga, gb)]


def _cos(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.double().flatten(), b.double().flatten()
    return float((a @ b) / (a.norm() * b.norm()).clamp(min=1e-30))


def residual_stats(disps, poses, batch, lc) -> dict:
    "The residual of the warp's correspondences at full resolution (scale 0), every source, valid pixels with an E."
    from epipolar_sfm.epipolar import epipolar_residual_coords, epipolar_weight
    from epipolar_sfm.geometry import pose_vec2mat, rotation_error, translation_direction_error, warp_coords
    from epipolar_sfm.losses import disp_to_depth
    K, E, ok = batch["K"], batch["E"], batch["E_ok"].bool()
    B, S = ok.shape
    r_all, r_mov, r_sta, r_fp = [], [], [], []
    rot, tdir, rot_gt, tdir_gt = [], [], [], []
    for s in range(S):
        D = disp_to_depth(disps[s if len(disps) > 1 else 0][0], lc.min_disp)
        T = pose_vec2mat(poses[:, s].float())
        uv, _, valid = warp_coords(D, T, K)
        r = epipolar_residual_coords(E[:, s], K, uv).abs()
        m = valid & ok[:, s].view(B, 1, 1, 1)
        r_all.append(r[m])
        if "moving" in batch:
            r_mov.append(r[m & batch["moving"]]); r_sta.append(r[m & ~batch["moving"]])
        # the same depth warped with the five-point pose (unit translation, rescaled to the predicted length): r = 0
        Tf = batch["prior_T"][:, s].clone()
        Tf[:, :3, 3] *= T[:, :3, 3].norm(dim=1, keepdim=True)
        uvf, _, vf = warp_coords(D, Tf, K)
        r_fp.append(epipolar_residual_coords(E[:, s], K, uvf).abs()[vf & ok[:, s].view(B, 1, 1, 1)])
        Tn, Fn = T.double().numpy(), batch["prior_T"][:, s].double().numpy()
        okn = ok[:, s].numpy()
        rot += list(np.degrees(rotation_error(Tn[okn, :3, :3], Fn[okn, :3, :3])))
        tdir += list(np.degrees(translation_direction_error(Tn[okn, :3, 3], Fn[okn, :3, 3])))
        if "gt_T" in batch:
            G = batch["gt_T"][:, s].double().numpy()
            rot_gt += list(np.degrees(rotation_error(Tn[:, :3, :3], G[:, :3, :3])))
            tdir_gt += list(np.degrees(translation_direction_error(Tn[:, :3, 3], G[:, :3, 3])))
    r = torch.cat(r_all)
    mean = lambda xs: float(torch.cat(xs).double().mean()) if xs and sum(x.numel() for x in xs) else float("nan")
    return dict(mean_abs_r=float(r.double().mean()), median_abs_r=float(r.double().median()),
                p99_abs_r=float(torch.quantile(r.double(), 0.99)) if r.numel() else float("nan"),
                mean_abs_r_moving=mean(r_mov), mean_abs_r_static=mean(r_sta),
                moving_pixels=int(sum(x.numel() for x in r_mov)),
                mean_weight_scale1=float(epipolar_weight(r, 1.0).double().mean()),
                mean_weight_train=float(epipolar_weight(r, lc.epipolar_scale, lc.epipolar_max_weight).double().mean()),
                max_abs_r_fivepoint_pose=float(torch.cat(r_fp).max()) if r_fp else float("nan"),
                rot_vs_fivepoint_deg=float(np.mean(rot)) if rot else float("nan"),
                tdir_vs_fivepoint_deg=float(np.mean(tdir)) if tdir else float("nan"),
                rot_vs_true_deg=float(np.mean(rot_gt)) if rot_gt else float("nan"),
                tdir_vs_true_deg=float(np.mean(tdir_gt)) if tdir_gt else float("nan"))


def measure(nets, batches, lc, scales=()) -> dict:
    """Per batch, then the mean over batches: gradient norms of the photometric term (a) weighted, (b) unweighted,
    (c) weighted with the weight detached, over the pose and the depth net, and the residual statistics; for each of
    `scales` the same with `epipolar_scale` set to it (keys `x<scale>_...`)."""
    from epipolar_sfm.geometry import pose_vec2mat
    from epipolar_sfm.losses import pose_prior_loss, total_loss
    photo = lc.replace(ssim=False, lambda_smooth=0.0, lambda_depth=0.0, epipolar_on_ssim=False)
    cfgs = dict(a=photo, b=photo.replace(epipolar=False), c=photo.replace(detach_weight=True), total=lc)
    for sc in scales:
        cfgs[f"a{sc:g}"] = photo.replace(epipolar_scale=float(sc))
        cfgs[f"c{sc:g}"] = photo.replace(epipolar_scale=float(sc), detach_weight=True)
    pp, dp = list(nets.pose_net.parameters()), list(nets.depth_net.parameters())
    rows = []
    nets.train()
    for batch in batches:
        disps, poses = nets(batch["tgt"], batch["srcs"])
        args = (batch["tgt"], batch["srcs"], disps, poses, batch["K"], batch["E"], batch["E_ok"])
        g, terms = {}, {}
        for k, c in cfgs.items():
            loss, terms[k] = total_loss(*args, c, prior_T=batch["prior_T"])
            g[k] = torch.autograd.grad(loss, pp + dp + [poses], retain_graph=True, allow_unused=True)
        P, Dn = len(pp), len(dp)
        pose_of, depth_of, vec_of = (lambda x: x[:P]), (lambda x: x[P:P + Dn]), (lambda x: x[-1])
        ok = batch["E_ok"].bool()
        B, S = ok.shape
        prior = pose_prior_loss(pose_vec2mat(poses.float().reshape(-1, 6)).reshape(B, S, 4, 4), batch["prior_T"], ok)
        g_prior = torch.autograd.grad(prior, [poses], retain_graph=True)[0]
        row = dict(E_ok_share=float(ok.float().mean()))
        for net, sel in (("pose", pose_of), ("depth", depth_of)):
            ga, gb, gc = sel(g["a"]), sel(g["b"]), sel(g["c"])
            row.update({f"{net}_weighted": _norm(ga), f"{net}_unweighted": _norm(gb), f"{net}_added": _norm(_diff(ga, gb)),
                        f"{net}_through_weight": _norm(_diff(ga, gc)), f"{net}_reweighting": _norm(_diff(gc, gb)),
                        f"{net}_total_objective": _norm(sel(g["total"]))})
        through = vec_of(g["a"]) - vec_of(g["c"])
        m = ok[..., None].expand_as(through)
        row["cos_through_weight_vs_prior"] = _cos(through[m], g_prior[m]) if m.any() else float("nan")
        row["cos_added_vs_prior"] = _cos((vec_of(g["a"]) - vec_of(g["b"]))[m], g_prior[m]) if m.any() else float("nan")
        for sc in scales:
            ga, gc, gb = g[f"a{sc:g}"], g[f"c{sc:g}"], g["b"]
            row[f"x{sc:g}_pose_added"] = _norm(_diff(pose_of(ga), pose_of(gb)))
            row[f"x{sc:g}_pose_through_weight"] = _norm(_diff(pose_of(ga), pose_of(gc)))
            row[f"x{sc:g}_depth_added"] = _norm(_diff(depth_of(ga), depth_of(gb)))
            row[f"x{sc:g}_depth_through_weight"] = _norm(_diff(depth_of(ga), depth_of(gc)))
            row[f"x{sc:g}_cos_through_weight_vs_prior"] = (_cos((vec_of(ga) - vec_of(gc))[m], g_prior[m])
                                                           if m.any() else float("nan"))
            row[f"x{sc:g}_epi_weight_logged"] = float(terms[f"a{sc:g}"]["epi_weight"])
        row["photo_weighted"], row["photo_unweighted"] = float(terms["a"]["photo"]), float(terms["b"]["photo"])
        row["epi_weight_logged"] = float(terms["a"]["epi_weight"])
        with torch.no_grad():
            row.update(residual_stats(disps, poses.detach(), batch, lc))
        if "gt_T" in batch:
            G, F = batch["gt_T"].double().numpy(), batch["prior_T"].double().numpy()
            from epipolar_sfm.geometry import rotation_error
            okn = ok.numpy()
            row["rot_fivepoint_vs_true_deg"] = float(np.degrees(rotation_error(F[okn][:, :3, :3], G[okn][:, :3, :3])).mean())
        rows.append(row)
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
    return dict(mean=mean, batches=rows)


def make_world(root: Path, frames: int, seed: int) -> Path:
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.prepare import build_cache
    from epipolar_sfm.synthetic import make_synthetic_dataset
    make_synthetic_dataset(root, n_sequences=1, n_frames=frames, size=SIZE, seed=seed, progress=False)
    for seq in KittiOdometry(root).sequences:
        if not seq.cache_path(SIZE).is_file(): build_cache(seq, size=SIZE, workers=0, progress=False)
    return root


def main(argv=None):
    here = Path(__file__).resolve().parent
    sys.path.insert(0, str(here.parent))
    from epipolar_sfm.studies.provenance import machine_info
    from epipolar_sfm.data import collate_snippets
    from epipolar_sfm.nets import Nets
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.trainer import build_datasets, build_nets, footage_config, train
    from epipolar_sfm.inference import load_checkpoint
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/epipolar-gradient", help="where the world and the run go")
    p.add_argument("--results", default="results/epipolar-gradient")
    p.add_argument("--data", default=None, help="a prepared synthetic world (default: render one under --out)")
    p.add_argument("--ckpt", default=None, help="measure this checkpoint or run folder instead of training")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--frames", type=int, default=60, help="frames of the rendered world's one sequence")
    p.add_argument("--world-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batches", type=int, default=4, help="fixed batches of 4 snippets, evenly spaced over the data")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--scales", type=float, nargs="*", default=[10, 100, 1000],
                   help="also measure the trained weights with epipolar_scale set to these (the weight study's axis)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    t0 = time.time()
    out = Path(a.out)
    data = Path(a.data) if a.data else make_world(out / f"world-{a.world_seed}-train", a.frames, a.world_seed)
    cfg = TrainConfig(data=str(data), variant="final", net={"width": 0.25}, size=SIZE, lr=1e-3, steps=a.steps, seed=a.seed,
                      workers=0, tensorboard="off", progress=False, ckpt_every=a.steps, log_every=25,
                      out=str(out / f"final-s{a.seed}"))
    cfg = footage_config(cfg)
    lc = cfg.variant_spec().loss
    ds, _ = build_datasets(TrainConfig.from_dict({**cfg.to_dict(), "augment": False}), verbose=False)
    step = max(1, (len(ds) - 4) // max(1, a.batches))
    batches = [collate_snippets([ds[k * step + i] for i in range(4)]) for k in range(a.batches)]
    res = {}
    if a.ckpt is None:
        init, _, _ = build_nets(cfg, torch.device("cpu"))
        res["init"] = measure(init, batches, lc, a.scales)
        print("init:", json.dumps({k: round(v, 5) for k, v in res["init"]["mean"].items()}), flush=True)
        t1 = time.time()
        run = train(cfg)
        train_min = (time.time() - t1) / 60
        ck = Path(run)
    else:
        ck, train_min = Path(a.ckpt), None
    m = load_checkpoint(ck, device="cpu")
    nets = Nets(m.depth_net, m.pose_net)
    res["trained"] = measure(nets, batches, m.cfg.variant_spec().loss, a.scales)
    res["trained"]["step"] = m.step
    print("trained:", json.dumps({k: round(v, 5) for k, v in res["trained"]["mean"].items()}), flush=True)
    argv_s = " ".join(["python", "bench/epipolar_gradient.py", *(argv if argv is not None else sys.argv[1:])])
    res.update(loss={k: v for k, v in lc.__dict__.items()}, batches=a.batches, batch_size=4, size=list(SIZE), scales=a.scales,
               data=str(data), checkpoint=str(m.path), steps=m.step)
    rdir = Path(a.results)
    rdir.mkdir(parents=True, exist_ok=True)
    from epipolar_sfm.core import atomic_write_text
    atomic_write_text(rdir / "gradient.json", json.dumps(res, indent=1) + "\n")
    mi = machine_info()
    inv = dict(date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=mi["commit"],
               cpu=mi["cpu"], threads=a.threads, parallel=1, cores=mi["cores"], seconds=time.time() - t0, argv=argv_s)
    meta = dict(kind="epipolar-gradient", command=argv_s, invocations=[inv], minutes=inv["seconds"] / 60,
                train_minutes=train_min)
    atomic_write_text(rdir / "meta.json", json.dumps(meta, indent=1) + "\n")
    print(f"wrote {rdir / 'gradient.json'} and meta.json ({meta['minutes']:.1f} min)")


if __name__ == "__main__":
    main()
