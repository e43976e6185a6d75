"""bench/prior_odometry.py: the footage it makes of odometry 06 (a folder of frames with K, and an odometry view of
the same files that eval-pose reads), K from calib.txt, and the CSV columns of an eval-pose result."""
import sys
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.core import fixture
from epipolar_sfm.data import KittiOdometry, open_dataset

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import prior_odometry as po  # noqa: E402


def test_K_is_P0s(tmp_path):
    c = tmp_path / "calib.txt"
    c.write_text("P0: 707.0912 0 601.8873 0 0 707.0912 183.1104 0 0 0 1 0\nP1: 1 2 3 4 5 6 7 8 9 10 11 12\n")
    assert po.odometry_K(c) == [707.0912, 707.0912, 601.8873, 183.1104]
    c.write_text("7.1e+02 0 6.0e+02 0 0 7.1e+02 1.8e+02 0 0 0 1 0\n")          # three lines of 12 numbers, no keys
    with pytest.raises(ValueError, match="calib.txt: expected a line 'P0: ' with 12 numbers"): po.odometry_K(c)


def test_the_footage_is_the_fixtures_frames_both_ways(tmp_path):
    src = fixture("kitti_odometry")
    if src is None: pytest.skip("fixture kitti_odometry absent")
    frames, K, odo = po.make_footage(tmp_path)
    names = sorted(p.name for p in frames.glob("*.png"))
    assert len(names) == 51 and names == sorted(p.name for p in (src / "sequences/06/image_0").glob("*.png"))
    assert (frames / names[0]).stat().st_ino == (odo / "sequences/06/image_0" / names[0]).stat().st_ino or \
        (frames / names[0]).read_bytes() == (src / "sequences/06/image_0" / names[0]).read_bytes()
    assert np.allclose(K, [707.0912, 707.0912, 601.8873, 183.1104])
    seq = KittiOdometry(odo, sequences=["06"], camera="image_0").sequences[0]
    assert len(seq) == 51 and seq.poses is not None and len(seq.poses) == 51
    assert len(open_dataset(frames, K=K).sequences[0]) == 51            # the user's folder of frames
    po.make_footage(tmp_path)                                          # again: nothing to redo, no error


def test_the_row_of_an_eval_pose_result():
    m = lambda v: dict(mean=v, std=0.1 * v)
    r = {"sequences": {"06": dict(ate=m(0.02), re=m(0.003), atde=m(0.05), n_snippets=49, drift=dict(t_err=None),
                                  five_point=dict(atde=m(0.005), model_atde=m(0.04)))}}
    assert po.pose_row(r) == dict(ate=0.02, re=0.003, atde=0.05, fivepoint_atde=0.005, model_atde_fivepoint_pairs=0.04,
                                  t_err=None, n_snippets=49)
    r["sequences"]["06"]["five_point"] = None                            # no five-point cache
    assert po.pose_row(r)["fivepoint_atde"] is None
