"""`epipolar-sfm tables` end to end on tiny runs (every table and figure written, rows labelled, the LaTeX a well-formed
tabular, a rerun reading the cached evaluations), the ablation table from a results folder, and bad input."""
import json
import re
import subprocess

import numpy as np
import pandas as pd
import pytest

from epipolar_sfm.studies.tables import (REPORTED, check_latex_tabular, depth_table, make_tiny_runs, pose_table, run_budget,
                                 run_config, train_command)

PNG = b"\x89PNG\r\n\x1a\n"


def _cache_counts(stdout: str) -> list:
    "Per evaluation line of `epipolar-sfm tables`: (evaluations read from the cache, evaluations computed)."
    return [(int(a), int(b)) for a, b in re.findall(r"(\d+) read from cache, (\d+) computed", stdout)]


def run(*args, timeout=600):
    return subprocess.run(["epipolar-sfm", *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    "Two 2-step runs (sfmlearner, final) on an 8-frame synthetic world, made once for the module (about 10 s)."
    import torch
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return make_tiny_runs(tmp_path_factory.mktemp("tables"))
    finally:
        torch.set_num_threads(n)


def test_cli_writes_every_table_and_figure_then_reads_the_cache(tiny, tmp_path):
    runs, data, out = [str(r) for r in tiny["runs"]], str(tiny["data"]), tmp_path / "out"
    args = ["tables", "--runs", *runs, "--out", out, "--data", data, "--odometry", data, "--sequences", "all"]
    r = run(*args)
    assert r.returncode == 0, r.stdout + r.stderr
    assert _cache_counts(r.stdout) == [(0, 2)] * 2, r.stdout            # per table: 0 read from cache, 2 computed
    for name, n_reported in (("depth_table", 15), ("pose_table", 33)):
        for ext in ("md", "tex", "csv"):
            assert (out / f"{name}.{ext}").stat().st_size > 0, (name, ext)
        assert str(out / f"{name}.md") in r.stdout
        csv = pd.read_csv(out / f"{name}.csv", dtype={"seq": str})
        assert all(s == REPORTED or s.startswith("measured (data: ") for s in csv.source), name
        assert (csv.source == REPORTED).sum() == n_reported
        for run_dir in runs:                   # each run's rows name its budget and its training command
            rows = csv[csv.source.str.contains(train_command(run_dir), regex=False)]
            assert len(rows) >= 1, (name, run_dir)
            assert all(f"budget: {run_budget(run_config(run_dir))}" in s for s in rows.source)
            assert "2 steps, batch 2, 208x64, width 0.125" in rows.source.iloc[0]
        shape = check_latex_tabular((out / f"{name}.tex").read_text())
        assert shape["rows"] == len(csv) + 1           # the header and one line per row
        md = (out / f"{name}.md").read_text()
        assert md.count("| reported (paper) |") == n_reported and "[1] measured (data: " in md
    depth = pd.read_csv(out / "depth_table.csv")
    assert sorted(set(depth["cap (m)"])) == [50, 80]
    assert list(depth[depth.source != REPORTED].method) == ["constant depth (median scaled)", "sfmlearner", "final"] * 2
    for fig in ("fig3_depth", "error_maps", "trajectories", "training_curves"):
        assert (out / f"{fig}.png").read_bytes()[:8] == PNG, fig
        assert str(out / f"{fig}.png") in r.stdout
    assert "## Depth table" in (out / "index.md").read_text()

    before = {p.name: p.read_bytes() for p in out.glob("*.csv")}
    r2 = run(*args)
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert _cache_counts(r2.stdout) == [(2, 0)] * 2, r2.stdout
    assert {p.name: p.read_bytes() for p in out.glob("*.csv")} == before


def test_ablation_table_from_a_results_folder(tmp_path):
    res = tmp_path / "results"
    res.mkdir()
    rows = [dict(run=f"{n}-s{s}", name=n, variant=n, seed=s, steps=600, depth_abs_rel=a, depth_a1=b, pose_ate=c,
                 pose_atde=d, const_abs_rel=0.48, fivepoint_atde=0.011)
            for n, s, a, b, c, d in (("final", 0, 0.29, 0.55, 0.010, 0.020), ("final", 1, 0.31, 0.58, 0.012, 0.030),
                                     ("final", 2, 0.36, 0.50, 0.011, 0.025), ("no-epi", 0, 0.33, 0.52, 0.013, 0.040))]
    pd.DataFrame(rows).to_csv(res / "results.csv", index=False)
    (res / "meta.json").write_text(json.dumps(dict(
        preset=dict(size=[64, 208], train_sequences=2, train_frames=120, test_sequences=1, test_frames=40, steps=600,
                    epochs=26, batch_size=4, width=0.25, synthetic=True), seeds=[0, 1, 2], world_seed=0,
        command="epipolar-sfm ablation --preset synthetic-cpu --results results/synthetic-cpu")))
    out = tmp_path / "out"
    r = run("tables", "--results", res, "--out", out)
    assert r.returncode == 0, r.stdout + r.stderr
    t = pd.read_csv(out / "ablation_table.csv")
    meas = t[t.source != REPORTED].set_index("method")
    a = np.array([0.29, 0.31, 0.36])
    assert meas.loc["final", "Abs Rel"] == pytest.approx(a.mean())
    assert meas.loc["final", "Abs Rel std"] == pytest.approx(a.std(ddof=1))
    assert meas.loc["final", "seeds"] == 3 and np.isnan(meas.loc["no-epi", "Abs Rel std"])
    assert meas.loc["constant depth (median scaled)", "Abs Rel"] == pytest.approx(0.48)
    assert meas.loc["five-point (SIFT + Nistér)", "ATDE"] == pytest.approx(0.011)
    assert all("budget: 600 steps, batch 4, 208x64, width 0.25, seeds 0, 1, 2" in s
               and "command: epipolar-sfm ablation --preset synthetic-cpu" in s for s in meas.source)
    assert list(t[t.source == REPORTED].method)[-1] == "Ours (final)"
    assert check_latex_tabular((out / "ablation_table.tex").read_text())["rows"] == len(t) + 1
    assert "0.320 ± 0.036" in (out / "ablation_table.md").read_text()


def test_a_missing_run_folder_is_named(tiny, tmp_path):
    missing = tmp_path / "no-such-run"
    out = tmp_path / "out"
    r = run("tables", "--runs", tiny["runs"][0], missing, "--out", out, "--data", tiny["data"])
    assert r.returncode == 1 and "no-such-run" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()                      # checked before anything is written
    with pytest.raises(FileNotFoundError, match="no-such-run"):
        depth_table([tiny["runs"][0], missing], tiny["data"])
    with pytest.raises(FileNotFoundError, match="no-such-run"):
        pose_table([missing], tiny["data"])


def test_other_bad_input(tiny, tmp_path, capsys):
    "Through `epipolar-sfm`'s entry point in this process (the subprocess path is tested above): one line naming the problem."
    from epipolar_sfm.studies.cli import main

    def cli(*args):
        rc = main(["tables", *map(str, args)])
        err = capsys.readouterr().err
        assert "Traceback" not in err
        return rc, err

    empty = tmp_path / "empty-run"
    empty.mkdir()
    rc, err = cli("--runs", empty, "--out", tmp_path / "o1")
    assert rc == 1 and "empty-run" in err and "checkpoint" in err, err
    rc, err = cli("--runs", tiny["runs"][0], "--out", tmp_path / "o2", "--data", tmp_path / "no-data-here")
    assert rc == 1 and "no-data-here" in err and "--data" in err, err
    rc, err = cli("--out", tmp_path / "o3")
    assert rc == 1 and "--runs" in err, err
    rc, err = cli("--runs", *tiny["runs"], "--names", "only-one", "--out", tmp_path / "o4")
    assert rc == 1 and "--names" in err, err
    rc, err = cli("--results", tmp_path, "--out", tmp_path / "o5")
    assert rc == 1 and "results.csv" in err, err
    with pytest.raises(SystemExit) as e:
        main(["tables", "--runs", str(tiny["runs"][0])])              # a usage error: argparse exits with status 2
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
    with pytest.raises(ValueError, match="data"):
        depth_table(tiny["runs"])                 # measured rows without evaluation data
    with pytest.raises(ValueError, match="3 cells"):
        check_latex_tabular("\\begin{tabular}{ll}\na & b & c \\\\\n\\end{tabular}")
