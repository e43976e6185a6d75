"""The README's KITTI recipe. By default each command as written goes through its subcommand's own argument parser
(every flag and value it uses exists); the slow test (pytest -m slow) runs the commands, as written, on a fabricated
KITTI raw tree (the real 2011_09_26 calibration, random frames, random velodyne scans) and the real odometry slice;
only smoke-size flags are appended (2 steps of a narrow network) and the odometry sequence is the fixture's (06)."""
import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.core import fixture

ROOT = Path(__file__).resolve().parents[1]
CALIB, ODO = fixture("kitti_raw_calib", "2011_09_26"), fixture("kitti_odometry")
SMOKE = {"train": ["--steps", "2", "--batch", "2", "--net", "width=0.125", "--no-progress"],
         "ablation": ["--steps", "2", "--only", "final", "--no-progress"]}


def recipe() -> list:
    text = (ROOT / "README.md").read_text()
    sec = text[text.index("## Training on KITTI"):]
    block = re.search(r"```sh\n(.*?)```", sec, re.S).group(1)
    lines = [l.split("#")[0].strip() for l in block.splitlines()]
    return [l for l in lines if l.startswith("epipolar-sfm ")]


def make_raw(root: Path):
    import cv2
    date = root / "2011_09_26"; date.mkdir(parents=True)
    for f in CALIB.iterdir(): shutil.copy(f, date / f.name)
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(0, 255, (47, 156, 3), dtype=np.uint8), (1282, 375), interpolation=cv2.INTER_CUBIC)
    # drive 0001: frames 1..10 are Eigen-Zhou training targets; drive 0002: an Eigen test scene (frames 42, 54, 69 are test images)
    for drive, n in (("2011_09_26_drive_0001_sync", 12), ("2011_09_26_drive_0002_sync", 71)):
        d, v = date / drive / "image_02" / "data", date / drive / "velodyne_points" / "data"
        d.mkdir(parents=True); v.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(d / f"{i:010d}.png"), np.ascontiguousarray(base[:, i % 40:i % 40 + 1242]))
            rng.uniform([2, -10, -1.5, 0], [60, 10, 1, 1], (4000, 4)).astype(np.float32).tofile(v / f"{i:010d}.bin")


STAGES = ["prepare", "train", "train", "eval-depth", "prepare", "eval-pose", "tables", "ablation"]


class _Parsed(Exception):
    "Raised by argparse.ArgumentParser.parse_args (patched) with the namespace: the command is parsed, nothing runs."


def test_the_kitti_recipe_parses_as_written(monkeypatch):
    from epipolar_sfm.studies import cli
    parse = argparse.ArgumentParser.parse_args
    def parse_and_stop(self, args=None, namespace=None): raise _Parsed(parse(self, args, namespace))
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_and_stop)
    cmds = recipe()
    assert [c.split()[1] for c in cmds] == STAGES
    for c in cmds:
        argv = shlex.split(c.replace("$KITTI_RAW", "/data/kitti_raw").replace("$KITTI_ODOM", "/data/kitti_odometry"))[1:]
        with pytest.raises(_Parsed) as got: cli._resolve(argv[0])(argv[1:])
        ns = vars(got.value.args[0])
        assert ns, c
        if argv[0] == "eval-pose": assert ns["sequences"] == ["09", "10"], ns
        if argv[0] == "ablation": assert ns["preset"] == "kitti", ns


@pytest.mark.slow
@pytest.mark.skipif(CALIB is None or ODO is None, reason="shared KITTI fixtures absent")
def test_the_kitti_recipe_runs_as_written(tmp_path):
    make_raw(tmp_path / "kitti_raw")
    shutil.copytree(ODO, tmp_path / "kitti_odometry")
    env = dict(os.environ, KITTI_RAW=str(tmp_path / "kitti_raw"), KITTI_ODOM=str(tmp_path / "kitti_odometry"), OMP_NUM_THREADS="1")
    cmds = recipe()
    assert [c.split()[1] for c in cmds] == STAGES
    for c in cmds:
        argv = shlex.split(os.path.expandvars(c.replace("$KITTI_RAW", env["KITTI_RAW"]).replace("$KITTI_ODOM", env["KITTI_ODOM"])))
        sub = argv[1]
        if sub == "eval-pose": argv[argv.index("--sequences") + 1:argv.index("--sequences") + 3] = ["06"]
        if sub == "tables": argv += ["--sequences", "06"]
        if sub == "prepare": argv += ["--no-progress"]
        argv += SMOKE.get(sub, [])
        r = subprocess.run([sys.executable, "-m", "epipolar_sfm.studies.cli", *argv[1:]], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{c}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}"
        assert "Traceback" not in r.stderr, r.stderr[-1500:]
    assert (tmp_path / "kitti_raw" / "gt_depths.npz").is_file()
    for f in ("depth_table.md", "depth_table.tex", "pose_table.csv", "fig3_depth.png"): assert (tmp_path / "tables" / f).is_file(), f
    assert (tmp_path / "runs" / "ablation" / "runs" / "final-s0" / "checkpoints" / "last.pt").is_file()
