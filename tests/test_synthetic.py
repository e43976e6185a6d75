"The synthetic world as a user runs it: the CLI, the files it writes, resume after a crash, bad input."
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from epipolar_sfm import synthetic as syn
from epipolar_sfm.kitti import read_depth_png
from epipolar_sfm.street import cached_street, stop_segment
from epipolar_sfm.street import SyntheticStreet
from epipolar_sfm.synthetic import cli_synth, make_synthetic_dataset

SIZE = (32, 104)


def files(root: Path):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def test_cli_writes_the_kitti_layout(tmp_path):
    out = tmp_path / "data"
    r = subprocess.run(["epipolar-sfm", "synth", "--out", str(out), "--sequences", "2", "--frames", "3",
                        "--size", "32x104", "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "6 frames written" in r.stdout
    expect = {"synthetic.json", "poses/00.txt", "poses/01.txt"}
    for s in ("00", "01"):
        expect |= {f"sequences/{s}/calib.txt", f"sequences/{s}/times.txt"}
        expect |= {f"sequences/{s}/{d}/{i:06d}.png" for d in ("image_2", "depth", "moving") for i in range(3)}
    assert set(files(out)) == expect
    calib = dict(line.split(":", 1) for line in (out / "sequences/00/calib.txt").read_text().splitlines())
    assert sorted(calib) == ["P0", "P1", "P2", "P3", "Tr"] and all(len(v.split()) == 12 for v in calib.values())
    poses = np.loadtxt(out / "poses/01.txt")
    assert poses.shape == (3, 12)
    np.testing.assert_allclose(poses[0], np.eye(4)[:3].ravel(), atol=1e-9)      # KITTI: first pose = I
    img = cv2.imread(str(out / "sequences/01/image_2/000002.png"))
    assert img.shape == (32, 104, 3) and img.dtype == np.uint8
    f = SyntheticStreet(0, 1, 3, size=SIZE).render(2)
    np.testing.assert_array_equal(img[:, :, ::-1], f.image)
    d = read_depth_png(out / "sequences/01/depth/000002.png")
    np.testing.assert_allclose(d, f.depth, atol=1 / 512 + 1e-6)
    m = cv2.imread(str(out / "sequences/01/moving/000002.png"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(m)) <= {0, 255}


def test_bad_arguments_are_clear_errors(tmp_path, capsys):
    assert cli_synth(["--out", str(tmp_path / "x"), "--size", "big"]) == 2
    assert "--size: expected HxW" in capsys.readouterr().err
    assert cli_synth(["--out", str(tmp_path / "x"), "--frames", "0", "--quiet"]) == 2
    assert "n_frames: expected an integer" in capsys.readouterr().err
    (tmp_path / "afile").write_text("hi")
    with pytest.raises(ValueError, match="out: expected a folder"):
        make_synthetic_dataset(tmp_path / "afile", 1, 1, size=SIZE, progress=False)
    with pytest.raises(ValueError, match="size: expected"):
        make_synthetic_dataset(tmp_path / "y", 1, 1, size=(32,), progress=False)
    with pytest.raises(ValueError, match="noise_std"):
        make_synthetic_dataset(tmp_path / "y", 1, 1, size=SIZE, noise_std=2.0, progress=False)


def test_a_crash_loses_nothing_and_a_rerun_resumes(tmp_path, monkeypatch):
    out = tmp_path / "data"
    real = syn.SyntheticStreet.render

    def flaky(self, i):
        if i == 2: raise RuntimeError("simulated crash")
        return real(self, i)

    monkeypatch.setattr(syn.SyntheticStreet, "render", flaky)
    cached_street.cache_clear()
    s = make_synthetic_dataset(out, 1, 4, size=SIZE, progress=False)
    assert s["written"] == 3 and [(q, i) for q, i, _ in s["failures"]] == [(0, 2)]
    assert "simulated crash" in s["failures"][0][2]
    assert not (out / "sequences/00/image_2/000002.png").exists()
    assert not [p for p in out.rglob(".*")]                          # no temporary files left behind
    monkeypatch.setattr(syn.SyntheticStreet, "render", real)
    cached_street.cache_clear()
    s = make_synthetic_dataset(out, 1, 4, size=SIZE, progress=False)
    assert (s["written"], s["skipped"], s["failures"]) == (1, 3, [])

    # a frame cut off between its files (depth written, image not) is redone on the next run
    (out / "sequences/00/image_2/000001.png").unlink()
    assert make_synthetic_dataset(out, 1, 4, size=SIZE, progress=False)["written"] == 1


def test_cli_reports_failed_frames(tmp_path, monkeypatch, capsys):
    real = syn.SyntheticStreet.render
    monkeypatch.setattr(syn.SyntheticStreet, "render", lambda self, i: (_ for _ in ()).throw(OSError("disk")) if i == 1 else real(self, i))
    cached_street.cache_clear()
    assert cli_synth(["--out", str(tmp_path / "d"), "--sequences", "1", "--frames", "3", "--size", "32x104", "--quiet"]) == 1
    assert "failed: sequence 00 frame 000001: OSError: disk" in capsys.readouterr().err
    cached_street.cache_clear()


def test_other_settings_are_refused_overwrite_rewrites(tmp_path):
    out = tmp_path / "data"
    make_synthetic_dataset(out, 1, 2, size=SIZE, seed=1, progress=False)
    with pytest.raises(ValueError, match="other settings"):
        make_synthetic_dataset(out, 1, 2, size=SIZE, seed=2, progress=False)
    s = make_synthetic_dataset(out, 1, 2, size=SIZE, seed=2, overwrite=True, progress=False)
    assert s["written"] == 2
    img = cv2.imread(str(out / "sequences/00/image_2/000001.png"))[:, :, ::-1]
    np.testing.assert_array_equal(img, SyntheticStreet(2, 0, 2, size=SIZE).render(1).image)


def test_parallel_workers_write_the_same_bytes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_synthetic_dataset(a, 2, 3, size=SIZE, seed=4, progress=False)
    make_synthetic_dataset(b, 2, 3, size=SIZE, seed=4, workers=2, progress=False)
    assert files(a) == files(b)
    for rel in files(a):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_longer_sequences_extend_shorter_ones(tmp_path):
    "Frame i does not depend on how many frames the sequence has: a rerun with more frames appends."
    out = tmp_path / "data"
    make_synthetic_dataset(out, 1, 3, size=SIZE, progress=False)
    first = (out / "sequences/00/image_2/000002.png").read_bytes()
    s = make_synthetic_dataset(out, 1, 6, size=SIZE, progress=False)
    assert (s["written"], s["skipped"]) == (3, 3)
    cached_street.cache_clear()
    make_synthetic_dataset(tmp_path / "fresh", 1, 6, size=SIZE, progress=False)
    assert (tmp_path / "fresh/sequences/00/image_2/000002.png").read_bytes() == first
    assert np.loadtxt(out / "poses/00.txt").shape == (6, 12)


def test_cli_renders_hard_footage(tmp_path):
    "`--speed-profile stop --follow`: the camera stands still for a fifth of the frames; two cars never move in the image."
    out = tmp_path / "hard"
    r = subprocess.run(["epipolar-sfm", "synth", "--out", str(out), "--sequences", "1", "--frames", "10",
                        "--size", "32x104", "--speed-profile", "stop", "--follow", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    a0, a1, a2, a3 = stop_segment(10)
    assert (a1, a2) == (4, 6)
    poses = np.loadtxt(out / "poses/00.txt").reshape(10, 3, 4)
    step = np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1)
    assert step[a1:a2].max() < 1e-9 and step[:a1].min() > 0.01 and step[a2:].min() > 0.01
    masks = [cv2.imread(str(out / f"sequences/00/moving/{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0 for i in range(10)]
    # the followers' pixels stay: a big part of the moving mask is the same in every frame
    assert np.logical_and.reduce(masks).sum() > 0.05 * masks[0].size
    h = subprocess.run(["epipolar-sfm", "synth", "--help"], capture_output=True, text=True, timeout=120).stdout
    assert "--speed-profile" in h and "--follow" in h and "queue at a light" in h
