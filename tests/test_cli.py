"The `epipolar-sfm` command end to end, as a user runs it."
import subprocess
import sys

import pytest


def run(*args, timeout=300):
    return subprocess.run(["epipolar-sfm", *args], capture_output=True, text=True, timeout=timeout)


def test_help_lists_every_command():
    from epipolar_sfm.cli import COMMANDS
    r = run("--help")
    assert r.returncode == 0, r.stderr
    for name in COMMANDS:
        assert f"  {name} " in r.stdout


def test_demo_runs_and_passes(tmp_path):
    r = run("demo", "--quick", "--out", str(tmp_path / "demo"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASSED" in r.stdout
    import json
    res = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert res["pairs_ok"] > 0 and res["steps"] == 3
    assert (tmp_path / "demo" / "data" / "world-0-train" / "sequences" / "00" / "essential_image_2_208x64.npz").exists()
    table = (tmp_path / "demo" / "depth_table.md").read_text()
    for row in ("| final |", "| sfmlearner |", "| constant depth |"): assert row in table, table
    assert (tmp_path / "demo" / "depth_maps.png").stat().st_size > 1000


def test_unknown_command_is_a_clear_error():
    r = run("frobnicate")
    assert r.returncode == 2
    assert "unknown command 'frobnicate'" in r.stderr


def test_version():
    import epipolar_sfm
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == epipolar_sfm.__version__


def test_module_is_importable_in_a_script():
    code = ("import torch; from epipolar_sfm.geometry import inverse_warp, pose_vec2mat;"
            "from epipolar_sfm.epipolar import essential_from_pose, epipolar_residual;"
            "T = pose_vec2mat(torch.zeros(1, 6)); print(inverse_warp(torch.rand(1, 3, 4, 5), torch.ones(1, 1, 4, 5), T, torch.eye(3))[1].all().item())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr
