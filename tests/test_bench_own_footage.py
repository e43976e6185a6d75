"""bench/own_footage.py: the footage it makes (KITTI-360 with a follower pasted in a queue) and the recipe it reads."""
import sys
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.core import fixture

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import own_footage as of  # noqa: E402


def test_the_followers_box_stands_on_the_road_at_its_depth():
    K = [552.554261, 552.554261, 682.049453, 238.769549]
    t, b, l, r = of.queue_box(K)
    c = of.QUEUE_CAR
    # back-project the bottom row's centre and intersect its ray with the road plane y = camera height (float64)
    ray = np.linalg.inv(np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]])) @ np.array([(l + r) / 2, b, 1.0])
    Z = c["camera_height_m"] / ray[1]
    assert abs(Z - c["depth_m"]) < 0.1, Z                          # rounding the row to a pixel: < 0.1 m at 9 m
    assert abs((b - t) * Z / K[1] - c["height_m"]) < 0.05 and abs((r - l) * Z / K[0] - c["width_m"]) < 0.05


def test_the_queue_footage_keeps_the_follower_in_place(tmp_path):
    src = fixture("kitti360_slice")
    if src is None: pytest.skip("fixture kitti360_slice absent")
    import cv2
    frames, K, ev = of.make_kitti360_queue(tmp_path)
    t, b, l, r = of.queue_box(K)
    imgs = sorted(frames.glob("*.png"))
    assert len(imgs) == 47 and (frames / "K.txt").is_file()
    first, last = cv2.imread(str(imgs[0])), cv2.imread(str(imgs[-1]))
    np.testing.assert_array_equal(first[t:b, l:r], last[t:b, l:r])  # the follower keeps its pixels
    assert np.abs(first.astype(int) - last.astype(int))[:t].mean() > 10   # while the street moves
    test = Path(ev[ev.index("--data") + 1])
    n = int(ev[ev.index("--frames") + 1].split("-")[0])
    dep = cv2.imread(str(test / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    orig = cv2.imread(str(src / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    patch, opatch = dep[t:b, l:r], orig[t:b, l:r]
    assert (patch > 0).sum() == (opatch > 0).sum() > 100
    np.testing.assert_allclose(patch[patch > 0] / 256, of.QUEUE_CAR["depth_m"], atol=1 / 256)
    outside = np.ones(dep.shape, bool); outside[t:b, l:r] = False
    np.testing.assert_array_equal(dep[outside], orig[outside])     # the rest of the lidar untouched


def test_the_recipe_is_read_from_the_readme():
    cmds = of.readme_recipe()
    assert "prepare" in cmds and "train" in cmds
    argv = of.recipe_commands(cmds, Path("f"), [1, 2, 3, 4], Path("r"), 10)
    tr = argv[1]
    assert tr[tr.index("--steps") + 1] == "10" and tr[tr.index("--data") + 1] == "f"
