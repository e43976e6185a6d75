"""`epipolar-sfm export` as a user runs it: ONNX (checked, run with onnxruntime) and TorchScript files of the depth and
pose networks of a run, and the ONNX depth on two real KITTI frames against `predict_depth`."""
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from epipolar_sfm.core import fixture

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")


def _env():
    return dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    "A run folder with the checkpoint of an untrained narrow `final` (2-view depth net) at 64x208."
    from epipolar_sfm.nets import Nets
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.checkpoints import save_checkpoint
    root = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(data="x", size=(64, 208), net={"width": 0.125}, out=str(root))
    torch.manual_seed(0)
    save_checkpoint(root / "checkpoints" / "last.pt", Nets(*cfg.variant_spec().net.build()), cfg)
    return root


def _export(*args):
    return subprocess.run(["epipolar-sfm", "export", *map(str, args)], capture_output=True, text=True, timeout=300, env=_env())


@pytest.mark.skipif(fixture("kitti_odometry") is None, reason="shared KITTI fixture absent")
def test_onnx_depth_on_real_frames_is_predict_depth(run, tmp_path):
    from epipolar_sfm.export import depth_at, image_input, run_onnx
    from epipolar_sfm.kitti import read_image
    from epipolar_sfm.inference import load_checkpoint, predict_depth
    r = _export(run, "--format", "onnx", "--out", tmp_path / "depth.onnx")
    assert r.returncode == 0, r.stderr
    print(r.stdout.strip())
    assert "inputs image_t, image_s Bx3x64x208" in r.stdout and "max relative difference to PyTorch" in r.stdout
    onnx.checker.check_model(onnx.load(str(tmp_path / "depth.onnx")))
    m = load_checkpoint(run, device="cpu")
    frames = sorted(fixture("kitti_odometry").rglob("image_0/*.png"))[:3]
    worst = 0.0
    for prev, cur in zip(frames, frames[1:]):                      # two target frames, each with its previous frame
        a_s, a_t = read_image(prev), read_image(cur)
        want = predict_depth(m, a_t, a_s)
        small = run_onnx(tmp_path / "depth.onnx", {"image_t": image_input(a_t, m.size), "image_s": image_input(a_s, m.size)})[0]
        got = depth_at(small[0, 0], a_t.shape[:2])
        assert got.shape == want.shape == (370, 1226)
        worst = max(worst, float((np.abs(got - want) / want).max()))
    print(f"ONNX (onnxruntime) against predict_depth on {len(frames) - 1} KITTI frames: max relative difference {worst:.2e}")
    assert worst < 1e-4


def test_torchscript_and_pose_exports(run, tmp_path):
    r = _export(run, "--format", "torchscript", "--batch", "2", "--out", tmp_path / "depth.pt")
    assert r.returncode == 0, r.stderr
    ts = torch.jit.load(str(tmp_path / "depth.pt"))
    with torch.no_grad(): assert ts(torch.rand(2, 3, 64, 208), torch.rand(2, 3, 64, 208)).shape == (2, 1, 64, 208)
    r = _export(run, "--net", "pose", "--out", tmp_path / "pose.onnx")
    assert r.returncode == 0, r.stderr
    sess = ort.InferenceSession(str(tmp_path / "pose.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["image_t", "image_s1", "image_s2"]
    x = {i.name: np.random.default_rng(0).random((3, 3, 64, 208), dtype=np.float32) for i in sess.get_inputs()}
    assert sess.run(None, x)[0].shape == (3, 2, 6)                 # a dynamic batch


def test_export_bad_input_is_one_line(run, tmp_path):
    r = _export(run, "--out", tmp_path / "depth.bin")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "depth.bin" in r.stderr and "--format" in r.stderr
    r = _export(tmp_path / "nope", "--out", tmp_path / "d.onnx")
    assert r.returncode == 1 and "nope" in r.stderr, r.stderr
