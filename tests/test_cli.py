"The `epipolar-sfm` command end to end, as a user runs it."
import subprocess
import sys

import pytest


def run(*args, timeout=300):
    return subprocess.run(["epipolar-sfm", *args], capture_output=True, text=True, timeout=timeout)


def test_help_lists_every_command():
    from epipolar_sfm.studies.cli import COMMANDS
    r = run("--help")
    assert r.returncode == 0, r.stderr
    for name in COMMANDS:
        assert f"  {name} " in r.stdout


def test_demo_runs_and_passes(tmp_path):
    import json
    import pandas as pd
    from epipolar_sfm.studies.demo import demo_table_markdown
    out, res_dir = tmp_path / "demo", tmp_path / "res"
    r = run("demo", "--quick", "--out", str(out), "--results", str(res_dir))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "PASSED" in r.stdout
    res = json.loads((out / "demo.json").read_text())
    assert res["steps"] == 3 and res["pairs_ok"] >= 0.9 * res["pairs"] and res["tdir_err_deg"] < 5, res
    from epipolar_sfm.moving import GEOMETRY_ROW
    assert [row["method"] for row in res["table"]] == ["final", "sfmlearner", "constant depth", GEOMETRY_ROW], res["table"]
    assert (out / "data" / "world-0-train" / "sequences" / "00" / "essential_image_2_208x64.npz").exists()
    table = (out / "depth_table.md").read_text()
    for row in ("| final |", "| sfmlearner |", "| constant depth |", f"| {GEOMETRY_ROW} |"): assert row in table, table
    assert (out / "depth_maps.png").stat().st_size > 1000
    # --results: the same files, and meta.json says how they were made; the table is its CSV under the demo's caption
    for f in ("depth_table.md", "depth_table.csv", "depth_maps.png", "demo.json"):
        assert (res_dir / f).read_bytes() == (out / f).read_bytes(), f
    meta = json.loads((res_dir / "meta.json").read_text())
    assert len(meta["invocations"]) == 1 and abs(meta["minutes"] - res["seconds"] / 60) < 1e-6, meta
    assert meta["command"].startswith("epipolar-sfm demo --quick") and meta["preset"]["steps"] == res["steps"], meta
    assert (res_dir / "depth_table.md").read_text() == demo_table_markdown(
        pd.read_csv(res_dir / "depth_table.csv").to_dict("records"), meta["preset"]["size"], res["steps"],
        meta["preset"]["batch_size"], meta["preset"]["width"])
    # the same command again over the finished runs: it says it reuses them, and scores them to the same table
    assert "reused_runs" not in res, res
    r = run("demo", "--quick", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    reused = next((l for l in r.stdout.splitlines() if "final and sfmlearner" in l), "")   # the line names both runs and their folder
    assert str(out / "runs") in reused, r.stdout
    again = json.loads((out / "demo.json").read_text())
    assert again["reused_runs"] == ["final", "sfmlearner"], again
    for a, b in zip(again["table"], res["table"]):            # one machine, the same checkpoints (4 decimals kept)
        assert a["method"] == b["method"] and abs(a["abs_rel"] - b["abs_rel"]) <= 2e-4, (a, b)


def test_unknown_command_is_a_clear_error():
    r = run("frobnicate")
    from epipolar_sfm.studies.cli import COMMANDS
    assert r.returncode == 2
    assert "'frobnicate'" in r.stderr and all(name in r.stderr for name in COMMANDS), r.stderr   # the culprit, and what exists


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


class _Parsed(Exception):
    "Raised in place of parsing: the parser is caught, nothing runs."


def _parser_of(name):
    "The argparse parser of subcommand `name`, caught at the moment it would parse (nothing runs)."
    import argparse
    from epipolar_sfm.studies.cli import _resolve
    fn, seen = _resolve(name), []
    def grab(self, args=None, namespace=None):
        seen.append(self); raise _Parsed
    old = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = grab
    try: fn([])
    except _Parsed: pass
    finally: argparse.ArgumentParser.parse_args = old
    assert seen, f"{name}: no argparse parser found"
    return seen[0]


def _without_help(parser):
    "Options and positionals whose help says nothing (absent, empty, or only '(default: ...)')."
    import re
    out = []
    for a in parser._actions:
        text = re.sub(r"\(default: [^)]*\)", "", a.help or "").strip()
        if len(text.split()) < 2: out.append(a.option_strings[0] if a.option_strings else a.dest)
    return out


# commands whose flags lack help in notebooks that other developers own right now: strict xfail, so the mark must go
# as soon as the flags have their help (the test then passes unexpectedly and fails)
PENDING: dict = {}          # command -> notebook, for flags still without help (strict xfail)


def _commands():
    from epipolar_sfm.studies.cli import COMMANDS
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=f"flags without help in nbs/{PENDING[n]}.ipynb"))
            if n in PENDING else n for n in COMMANDS]


@pytest.mark.parametrize("name", _commands())
def test_every_flag_has_help(name):
    missing = _without_help(_parser_of(name))
    assert not missing, f"epipolar-sfm {name}: flags without help: {missing}"


def test_train_help_comes_from_the_config_fields():
    import dataclasses
    from epipolar_sfm.config import TrainConfig, field_help
    helps = field_help(TrainConfig)
    assert set(helps) == {f.name for f in dataclasses.fields(TrainConfig)}, "a TrainConfig field without its help"
    assert all(len(h.split()) >= 2 for h in helps.values()), [k for k, h in helps.items() if len(h.split()) < 2]
    r = run("train", "--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())                  # argparse wraps the help: compare without the line breaks
    for name in ("size", "batch_size", "ckpt_every", "out"):
        assert " ".join(helps[name].split()) in text, (name, helps[name])
    lines = r.stdout.splitlines()
    i = next(i for i, line in enumerate(lines) if line.strip().startswith("--size"))
    print("\n".join(lines[i:i + 3]))
