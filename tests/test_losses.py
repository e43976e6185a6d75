"""Cross-notebook tests of the losses (nbs/17_losses.ipynb) with the nets (nbs/18_nets.ipynb):
the interface the training step uses, bad input, autocast, and one optimisation run (slow)."""
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from epipolar_sfm.epipolar import essential_from_pose
from epipolar_sfm.geometry import pose_vec2mat
from epipolar_sfm.losses import (LOSS_VARIANTS, LossConfig, depth_consistency_loss, loss_variant,
                                 photometric_loss, smoothness_loss, ssim, total_loss)
from epipolar_sfm.nets import NET_VARIANTS, depth_passes, variant


def np_ssim(x, y, C1=0.01 ** 2, C2=0.03 ** 2):
    "Float64 reference: explicit 3x3 windows over a reflection-padded image."
    C, H, W = x.shape
    xp = np.pad(x, ((0, 0), (1, 1), (1, 1)), mode="reflect")
    yp = np.pad(y, ((0, 0), (1, 1), (1, 1)), mode="reflect")
    out = np.zeros((C, H, W))
    for c in range(C):
        for i in range(H):
            for j in range(W):
                a, b = xp[c, i:i + 3, j:j + 3].ravel(), yp[c, i:i + 3, j:j + 3].ravel()
                ma, mb = a.mean(), b.mean()
                va, vb = a.var(), b.var()
                cab = ((a - ma) * (b - mb)).mean()
                out[c, i, j] = (2 * ma * mb + C1) * (2 * cab + C2) / ((ma ** 2 + mb ** 2 + C1) * (va + vb + C2))
    return out


def test_ssim_matches_numpy():
    rng = np.random.default_rng(5)
    x = rng.random((3, 11, 13))
    y = np.clip(x + 0.2 * rng.standard_normal(x.shape), 0, 1)
    got = ssim(torch.tensor(x, dtype=torch.float32)[None], torch.tensor(y, dtype=torch.float32)[None])[0]
    # float32 variances as E[x^2] - mu^2 carry ~4 x 2^-24 absolute error, divided by sigma_x^2 + sigma_y^2 + C2
    # (> 0.01 in these windows): below 1e-4
    np.testing.assert_allclose(got.double().numpy(), np_ssim(x, y), atol=1e-4)


def shifted_snippet(B=2, H=48, W=96, shift=2, seed=0):
    "Sources = target shifted by +-shift px: a fronto-parallel plane at depth 1 seen under x-translation."
    g = torch.Generator().manual_seed(seed)
    base = F.interpolate(torch.rand(B, 3, H // 4, W // 4 + 4, generator=g), size=(H, W + 16),
                         mode="bicubic", align_corners=False).clamp(0, 1)
    tgt = base[..., 8:8 + W]
    srcs = torch.stack([base[..., 8 - shift:8 - shift + W], base[..., 8 + shift:8 + shift + W]], 1)
    f = 50.0
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]).expand(B, 3, 3)
    T = torch.eye(4).repeat(B, 2, 1, 1)
    # src0[u] = base[u + 8 - shift] = tgt[u - shift]: target pixel u is seen at u_s = u + shift in source 0,
    # u_s = u + f t_x / Z with Z = 1  =>  t_x = +shift / f (source 1: the opposite)
    T[:, 0, 0, 3] = shift / f
    T[:, 1, 0, 3] = -shift / f
    E = essential_from_pose(T.reshape(-1, 4, 4)).reshape(B, 2, 3, 3)
    return tgt, srcs, K, T, E


def pyramid(d, n=4):
    return [d] + [F.interpolate(d, scale_factor=0.5 ** l, mode="area") for l in range(1, n)]


@pytest.mark.parametrize("name", sorted(LOSS_VARIANTS))
def test_true_geometry_beats_perturbed(name):
    tgt, srcs, K, T, E = shifted_snippet()
    B, _, H, W = tgt.shape
    cfg = loss_variant(name)
    n_pass = 2 if NET_VARIANTS[name].n_views == 2 else 1

    def loss(depth, T_):
        d = pyramid(1.0 / depth)
        return total_loss(tgt, srcs, [d] * n_pass, T_, K, E, None, cfg)[0].item()

    ones = torch.ones(B, 1, H, W)
    true = loss(ones, T)
    assert loss(1.5 * ones, T) > true
    Tp = T.clone(); Tp[:, :, 1, 3] += 0.03
    assert loss(ones, Tp) > true


def test_perfect_reconstruction_is_zero():
    tgt, _, K, _, _ = shifted_snippet()
    B = tgt.shape[0]
    I4 = torch.eye(4).repeat(B, 2, 1, 1)
    d = pyramid(torch.full((B, 1) + tgt.shape[-2:], 0.7))
    for name, cfg in LOSS_VARIANTS.items():
        E0 = torch.zeros(B, 2, 3, 3)
        tot, terms = total_loss(tgt, [tgt, tgt], [d, d], I4, K, E0, None, cfg)
        # the identity warp returns each pixel within a few float32 ulp of its grid position (ulp 7.6e-6 px at
        # coordinates below 128); bilinear sampling turns 4 ulp into 2 x 3e-5 x 0.26 (the texture's largest neighbour
        # difference) per pixel, x 4 scales x 2 sources: 1.3e-4, SSIM's rounding on top: below 2e-4
        assert abs(tot.item()) < 2e-4, name


def test_hand_computed_terms():
    # second-order smoothness of u^2 on a flat image = 2; first order of 3u on the ramp 0.1u = 3 exp(-0.1)
    u = torch.arange(8, dtype=torch.float64).expand(1, 1, 5, 8)
    assert math.isclose(smoothness_loss(u ** 2, torch.zeros(1, 3, 5, 8, dtype=torch.float64)).item(), 2.0)
    assert math.isclose(smoothness_loss(3 * u, 0.1 * u.expand(1, 3, 5, 8), "first").item(), 3 * math.exp(-0.1))
    assert math.isclose(depth_consistency_loss([u, u + 0.25]).item(), 0.25)
    assert math.isclose(photometric_loss(torch.zeros(1, 3, 2, 2), torch.full((1, 3, 2, 2), 0.4)).item(), 0.4,
                        rel_tol=1e-6)


def test_autocast_and_channels_last_do_not_change_the_loss():
    tgt, srcs, K, T, E = shifted_snippet()
    B, _, H, W = tgt.shape
    g = torch.Generator().manual_seed(1)
    d = pyramid(0.5 + torch.rand(B, 1, H, W, generator=g))
    ref, _ = total_loss(tgt, srcs, [d, d], T, K, E)
    with torch.autocast("cpu", torch.bfloat16):
        got, terms = total_loss(tgt, srcs, [[x.bfloat16() for x in d]] * 2, T, K, E)
    assert got.dtype == torch.float32
    assert abs(got.item() - ref.item()) < 2e-2 * abs(ref.item())   # bf16 inputs: ~3 significant digits
    cl = lambda x: x.contiguous(memory_format=torch.channels_last)
    got_cl, _ = total_loss(cl(tgt), [cl(s) for s in srcs.unbind(1)], [[cl(x) for x in d]] * 2, T, K, E)
    assert abs(got_cl.item() - ref.item()) < 1e-5 * abs(ref.item())


def test_bad_input_names_the_argument():
    tgt, srcs, K, T, E = shifted_snippet()
    d = pyramid(torch.ones(2, 1, 48, 96))
    with pytest.raises(ValueError, match="E: required"):
        total_loss(tgt, srcs, [d], T, K, None)
    with pytest.raises(ValueError, match="target"):
        total_loss(tgt[0], srcs, [d], T, K, E)
    with pytest.raises(ValueError, match=r"disps\[0\]\[1\]"):
        total_loss(tgt, srcs, [[d[0], d[1][:1]]], T, K, E)
    with pytest.raises(ValueError, match="poses"):
        total_loss(tgt, srcs, [d], T[:, :1], K, E)
    nan = tgt.clone(); nan[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="target: expected finite"):
        total_loss(nan, srcs, [d], T, K, E)
    with pytest.raises(ValueError, match="LossConfig.multiscale"):
        LossConfig(multiscale="both")
    with pytest.raises(ValueError, match="variant"):
        variant("final2")


# one per distinct network configuration (first-order and no-epi share final's nets; their losses are
# exercised above); three-view-large (171 M parameters) is covered by the nets notebook at a small size
@pytest.mark.parametrize("name", ["final", "single-view", "sfmlearner", "three-view"])
def test_every_variant_runs_end_to_end(name):
    v = variant(name)
    torch.manual_seed(0)
    dnet, pnet = v.net.build()
    tgt, srcs, K, T, E = shifted_snippet(H=64, W=96)
    disps = depth_passes(dnet, tgt, srcs)
    poses = pnet(torch.cat([tgt, *srcs.unbind(1)], 1))
    ok = torch.tensor([[True, False], [True, True]])
    loss, terms = total_loss(tgt, srcs, disps, poses, K, E, ok, v.loss)
    loss.backward()
    assert torch.isfinite(loss) and loss > 0
    assert set(terms) >= {"photo", "ssim", "smooth", "depth", "total", "epi_weight", "valid"}
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pnet.parameters())


@pytest.mark.slow
def test_adam_steps_lower_the_final_loss():
    v = variant("final")
    torch.manual_seed(0)
    dnet, pnet = v.net.build()
    tgt, srcs, K, T, E = shifted_snippet(H=64, W=128)
    opt = torch.optim.Adam([*dnet.parameters(), *pnet.parameters()], lr=2e-4)
    step = lambda: total_loss(tgt, srcs, depth_passes(dnet, tgt, srcs),
                              pnet(torch.cat([tgt, *srcs.unbind(1)], 1)), K, E, None, v.loss)[0]
    first = None
    for _ in range(25):
        loss = step()
        first = loss.item() if first is None else first
        opt.zero_grad(); loss.backward(); opt.step()
    with torch.no_grad():
        assert step().item() < 0.9 * first
