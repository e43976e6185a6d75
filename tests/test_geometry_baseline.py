"""bench/geometry_baseline.py: geometry alone scored on a study's held-out frames, beside the study's own constant depth;
the committed geometry.json files and the rows the report builds from them."""
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import geometry_baseline as gb  # noqa: E402

from epipolar_sfm.depth_metrics import evaluate_depth_maps  # noqa: E402
from epipolar_sfm.moving import GEOMETRY_ROW, geometry_markdown_row, read_geometry, with_geometry_row  # noqa: E402


def _study(folder: Path, **preset) -> Path:
    "A synthetic study's results folder with a meta.json of a tiny preset (5 held-out frames at 208x64)."
    folder.mkdir(parents=True, exist_ok=True)
    p = dict(size=[64, 208], test_sequences=1, test_frames=5, synthetic=True, world=[], **preset)
    (folder / "meta.json").write_text(json.dumps(dict(preset=p, world_seed=0, command="x")))
    return folder


def test_a_study_is_scored_beside_its_own_constant(tmp_path):
    study, work = _study(tmp_path / "res"), tmp_path / "work"
    g = gb.score(study, work)
    assert (study / "geometry.json").is_file() and read_geometry(study) == json.loads((study / "geometry.json").read_text())
    assert g["row"] == GEOMETRY_ROW and g["n_images"] == 5 and g["constant_matches"] is None and g["study_constant_abs_rel"] is None
    assert set(g["metrics"]) == set(gb.METRICS) and set(g["variants"]) == {"upsample 1"}
    assert g["command"] == f"python bench/geometry_baseline.py --results {study.as_posix()}" and g["cpu"] and g["date"]
    # the constant, independently: median-scaled ones on the rendered world's true depth (the world the study holds out)
    from epipolar_sfm.data import KittiOdometry, read_gt_depth
    world = next(work.iterdir())
    assert world.name == "world-0-test-1x5-208x64"
    gts = [read_gt_depth(p) for p in KittiOdometry(world).sequences[0].depth]
    const = evaluate_depth_maps(gts, [np.ones((64, 208))] * 5, crop=None)["constant"]["abs_rel"]
    assert abs(g["constant_abs_rel"] - const) < 1e-9
    assert g["metrics"]["abs_rel"] < g["constant_abs_rel"] and 0.5 < g["valid"] <= 1
    assert [x["no_pose"] for x in g["per_image"]] == [0] * 5
    assert abs(np.mean([x["abs_rel"] for x in g["per_image"]]) - g["metrics"]["abs_rel"]) < 1e-4
    # the study's table holds its constant: the same frames agree, other frames are flagged and the command exits 1
    pd.DataFrame([dict(name="final", const_abs_rel=const)]).to_csv(study / "results.csv", index=False)
    assert gb.study_constant(study) == pytest.approx(const, abs=1e-12)
    pd.DataFrame([dict(name="final", const_abs_rel=const + 0.01)]).to_csv(study / "results.csv", index=False)
    assert gb.main(["--results", str(study), "--work", str(work)]) == 1
    assert read_geometry(study)["constant_matches"] is False


def test_the_demo_table_gives_the_constant(tmp_path):
    d = tmp_path / "demo"; d.mkdir()
    pd.DataFrame([dict(method="final", abs_rel=0.26), dict(method="constant depth", abs_rel=0.5384)]).to_csv(d / "depth_table.csv", index=False)
    assert gb.study_constant(d) == 0.5384
    assert gb.study_constant(tmp_path) is None


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as e: gb.main([])
    assert e.value.code == 2 and "give --results FOLDER ... or --all" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e: gb.main(["--results", str(tmp_path)])
    assert e.value.code == 2 and "not a study's results folder" in capsys.readouterr().err


@pytest.mark.parametrize("study", gb.STUDIES)
def test_committed_geometry_rows(study):
    "Each committed study's geometry.json: the constant is the study's own, and the report's row says its numbers."
    folder = ROOT / study
    if not (folder / "geometry.json").is_file(): pytest.skip(f"{study}/geometry.json not committed")
    g = read_geometry(folder)
    assert g["constant_matches"] is True, (g["constant_abs_rel"], g["study_constant_abs_rel"])
    assert abs(g["constant_abs_rel"] - gb.study_constant(folder)) <= gb.MATCH_TOL
    assert g["command"].startswith("python bench/geometry_baseline.py") and g["commit"] and g["cpu"]
    table = next((folder / f for f in ("ablation_table.md", "real_table.md", "depth_table.md") if (folder / f).is_file()), None)
    if table is None: return
    text = table.read_text()
    digits = 4 if table.name == "depth_table.md" else 3
    # a study's tables carry the row (`ablation.study_tables` renders it); a demo run before the row gets it inserted
    out = text if f"| {GEOMETRY_ROW} |" in text else with_geometry_row(text, folder, digits=digits)
    lines = out.split("\n")
    assert sum(l.startswith(f"| {GEOMETRY_ROW} |") for l in lines) == 1
    i = next(k for k, l in enumerate(lines) if l.startswith(f"| {GEOMETRY_ROW} |"))
    head = next(l for l in lines if l.startswith("|"))
    assert lines[i].count("|") == head.count("|"), (lines[i], head)
    assert f" {g['metrics']['abs_rel']:.{digits}f} |" in lines[i]
    if any(l.startswith("| constant depth") for l in lines): assert lines[i + 1].startswith("| constant depth")
    assert geometry_markdown_row(folder, head, digits) == lines[i]
