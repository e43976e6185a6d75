"""Tests of the networks (nbs/18_nets.ipynb) as the training step uses them."""
import pytest
import torch

from epipolar_sfm.nets import DepthNet, NetConfig, PoseNet, depth_passes, variant


def n_params(m):
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


@pytest.mark.parametrize("n_views,H,W", [(1, 37, 61), (2, 64, 96), (3, 50, 130)])
def test_depth_net_shapes_positive_unit_mean(n_views, H, W):
    torch.manual_seed(0)
    net = DepthNet(n_views).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3 * n_views, H, W))
    assert [tuple(d.shape) for d in out] == [(2, 1, -(-H // 2 ** l), -(-W // 2 ** l)) for l in range(4)]
    for d in out:
        assert (d > 0).all()
        torch.testing.assert_close(d.mean(dim=(2, 3)), torch.ones(2, 1), rtol=0, atol=1e-5)


def test_unnormalised_baseline_is_in_sigmoid_range():
    net = DepthNet(1, batch_norm=False, normalize=False).eval()
    with torch.no_grad():
        out = net(torch.rand(1, 3, 64, 64))
    for d in out:
        assert (d >= 0.01).all() and (d <= 10.01).all()


def test_pose_net_output_and_sources_order():
    torch.manual_seed(0)
    net = PoseNet(3).eval()
    with torch.no_grad():
        p = net(torch.rand(3, 9, 64, 96))
    assert p.shape == (3, 2, 6)
    assert p.abs().max() < 1.0                                   # the 0.01 output scale keeps it small


def test_depth_passes_batch_equals_separate_calls_in_eval():
    torch.manual_seed(0)
    net = DepthNet(2).eval()
    tgt, srcs = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    with torch.no_grad():
        passes = depth_passes(net, tgt, srcs)
        for s in range(2):
            sep = net(torch.cat([tgt, srcs[:, s]], 1))
            for a, b in zip(passes[s], sep):
                torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_fewer_parameters_than_sfmlearner_with_explainability():
    # SfmLearner-PyTorch's explainability decoder: 5 ConvTranspose2d(k=4) 256-256-128-64-32-16 from conv5,
    # 4 mask predictors (3x3, 2 channels) on the 128, 64, 32, 16 channel stages; its pose encoder is ours
    # without batch norm.
    exp = sum(ci * co * 16 + co for ci, co in [(256, 256), (256, 128), (128, 64), (64, 32), (32, 16)])
    exp += sum(c * 2 * 9 + 2 for c in (128, 64, 32, 16))
    sfm = n_params(DepthNet(1, batch_norm=False)) + n_params(PoseNet(3, batch_norm=False)) + exp
    ours = sum(n_params(m) for m in NetConfig().build())
    assert ours < sfm


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_views"):
        DepthNet(0)
    with pytest.raises(ValueError, match="kernel_growth"):
        DepthNet(2, kernel_growth=3)
    with pytest.raises(ValueError, match="n_frames"):
        PoseNet(1)
    with pytest.raises(ValueError, match=r"x: expected shape \(\*, 9, \*, \*\)"):
        PoseNet(3)(torch.rand(1, 6, 32, 32))
    assert variant("three-view-large").net.kernel_growth == 4
