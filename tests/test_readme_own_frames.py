"""The README's "Your own frames" recipe, run as written on real footage with a stop: KITTI-360 frames of the shared
fixture with one frame repeated (a queue at a light) and their lidar depth in depth/. Smoke flags make it short
(2 steps, width 0.125, 64x208); the commands, their order and their other flags are the README's."""
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from epipolar_sfm.core import fixture, repo_root

K360 = fixture("kitti360_slice")
pytestmark = pytest.mark.skipif(K360 is None, reason="fixture kitti360_slice absent (shared/fixtures)")


def recipe() -> list:
    text = (repo_root(Path(__file__).parent) / "README.md").read_text()
    sec = text[text.index("## Your own frames"):]
    block = re.search(r"```sh\n(.*?)```", sec, re.S).group(1)
    return [l.split("#")[0].strip() for l in block.splitlines() if l.strip() and not l.startswith("#")]


@pytest.fixture(scope="module")
def own_frames_run(tmp_path_factory):
    """The recipe's commands run as written in a fresh folder on the footage with a stop: (folder, the output of each
    command). Its runs/mine is the run that the refinement recipe below goes on from."""
    tmp_path = tmp_path_factory.mktemp("own_frames")
    frames = tmp_path / "my_frames"; (frames / "depth").mkdir(parents=True)
    order = list(range(3030, 3035)) + [3034] * 20 + list(range(3035, 3040))      # frames 4-24 stand still: longer than
    # the farthest source (--max-stride 8) on both sides, so the middle of the stop cannot be bridged
    for i, f in enumerate(order):
        shutil.copy(K360 / "frames" / f"000000{f}.png", frames / f"{i:06d}.png")
        shutil.copy(K360 / "depth" / f"000000{f}.png", frames / "depth" / f"{i:06d}.png")
    fx, fy, cx, cy = (K360 / "K.txt").read_text().split()
    lines = recipe()
    assert [l.split()[1] for l in lines] == ["prepare", "train", "predict", "eval-depth"], lines
    outs = []
    for line in lines:
        argv = shlex.split(line)[1:]
        if argv[0] == "prepare":
            k = argv.index("--K"); argv[k + 1:k + 5] = [fx, fy, cx, cy]
            argv += ["--workers", "0", "--no-progress"]
        if "--size" in argv:
            k = argv.index("--size"); argv[k + 1:k + 3] = ["64", "208"]
        if argv[0] == "train":
            k = argv.index("--steps"); argv[k + 1] = "2"
            argv += ["--net", "width=0.125", "--workers", "0", "--no-progress", "--tensorboard", "off"]
        if argv[0] == "eval-depth":
            k = argv.index("--frames"); argv[k + 1] = "25-29"
        r = subprocess.run([sys.executable, "-m", "epipolar_sfm.studies.cli", *argv], cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, (line, r.stdout[-2000:], r.stderr[-2000:])
        outs.append(r.stdout + r.stderr)
    return tmp_path, outs


def test_own_frames_recipe_on_footage_with_a_stop(own_frames_run):
    tmp_path, (prep, train, pred, ev) = own_frames_run
    # the stop is measured and its snippets are left out, and both prepare and train say how many and why
    m = re.search(r"(\d+) of (\d+) snippets used; left out: static camera x(\d+)", prep)
    assert m and int(m.group(3)) >= 1 and int(m.group(1)) + int(m.group(3)) == int(m.group(2)), prep
    assert f"left out: static camera x{m.group(3)}" in train, train
    assert (tmp_path / "depth_of_my_frames").is_dir() and list((tmp_path / "depth_of_my_frames").glob("*_depth.npy"))
    assert "abs_rel" in ev.lower().replace(" ", "_") or "Abs Rel" in ev, ev
    assert "25-29" in ev, ev


def refine_recipe() -> list:
    text = (repo_root(Path(__file__).parent) / "README.md").read_text()
    sec = text[text.index("**A trained model on footage it has not seen"):]
    block = re.search(r"```sh\n(.*?)```", sec, re.S).group(1)
    return [l.split("#")[0].strip() for l in block.splitlines() if l.strip() and not l.startswith("#")]


def _cli(argv, cwd):
    r = subprocess.run([sys.executable, "-m", "epipolar_sfm.studies.cli", *argv], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (argv, r.stdout[-2000:], r.stderr[-2000:])
    return r.stdout + r.stderr


def test_readme_refine_recipe_on_frames_the_run_has_not_seen(own_frames_run):
    """The README's refinement commands, as written, on KITTI-360 frames 3040-3049 (smoke flags: 64x208, 2 steps), from
    the runs/mine of the own-frames recipe (frames 3030-3039): the refined run starts from runs/mine and predicts depth."""
    tmp_path, _ = own_frames_run
    fx, fy, cx, cy = (K360 / "K.txt").read_text().split()
    (tmp_path / "new_frames").mkdir()
    for f in range(3040, 3050): shutil.copy(K360 / "frames" / f"000000{f}.png", tmp_path / "new_frames" / f"000000{f}.png")
    lines = refine_recipe()
    assert [l.split()[1] for l in lines] == ["prepare", "refine", "predict"], lines
    for line in lines:
        argv = shlex.split(line)[1:]
        if argv[0] == "prepare":
            k = argv.index("--K"); argv[k + 1:k + 5] = [fx, fy, cx, cy]
            k = argv.index("--size"); argv[k + 1:k + 3] = ["64", "208"]
            argv += ["--workers", "0", "--no-progress"]
        if argv[0] == "refine": argv += ["--steps", "2", "--workers", "0", "--no-progress"]
        out = _cli(argv, tmp_path)
    refined = tmp_path / "runs/mine/refined/new_frames"
    cfg = json.loads((refined / "config.json").read_text())
    assert (cfg["init"], cfg["data"], cfg["steps"], cfg["size"]) == ("runs/mine", "new_frames", 2, [64, 208]), cfg
    assert len(list((tmp_path / "depth_of_new_frames").glob("*_depth.npy"))) == 10, out
