"""The deviations list (`epipolar_sfm.paper.DEVIATIONS`) against the code it describes: every restoring flag names a
real setting and is what `TrainConfig.paper()` / `epipolar-sfm train --paper` apply, nothing else changes, every quote
is the paper's; and, by `epipolar_sfm.studies.deviations`, every flag is checked against the command line, every
measure reads from its results file and the table keeps one cell per column."""
import contextlib
import dataclasses
import io
import json
import re

import pytest

from epipolar_sfm.core import repo_root
from epipolar_sfm.paper import (DEVIATIONS, PAPER_VARIANTS, Deviation, Flag, Measure, paper_commands, paper_latex, paper_settings,
                                quote_problems)
from epipolar_sfm.studies.deviations import deviations_markdown, flag_problems, measure_problems, read_measure
from epipolar_sfm.config import TrainConfig
from epipolar_sfm.trainer import config_from_args


def _resolved(cfg: TrainConfig, f: Flag):
    "The value a training flag takes in `cfg`: the config's field, or the field of its resolved LossConfig / NetConfig."
    where, name = f.target
    if where == "train": return getattr(cfg, name)
    return getattr(getattr(cfg.variant_spec(), where), name)


def test_every_flag_names_a_real_setting():
    assert flag_problems() == []


def test_a_renamed_field_or_value_is_a_problem():
    rows = [Deviation("t", "p", "c", "w", restore=(Flag("augmentation", False),)),
            Deviation("u", "p", "c", "w", restore=(Flag("loss.lambda_smoothness", 0.2),), other=(Flag("net.widht", 1.0),)),
            Deviation("v", "p", "c", "w", restore=(Flag("loss.multiscale", "full"), Flag("precision", "fp64"))),
            Deviation("x", "p", "c", "w", restore=(Flag("--estimator", "ransac", command="fivepoint"),
                                                   Flag("--method", "lmeds", command="fivepoint"), Flag("--x", command="nope")))]
    probs = flag_problems(rows)
    assert len(probs) == 8, probs
    assert [p.split(":")[0] for p in probs] == ["t", "u", "u", "v", "v", "x", "x", "x"]


@pytest.mark.parametrize("v", PAPER_VARIANTS)
def test_paper_applies_every_restoring_flag_and_nothing_else(v):
    cfg, base = TrainConfig.paper(variant=v), TrainConfig(variant=v)
    flagged = set()
    for row in DEVIATIONS:
        for f in row.restore:
            if f.applies(v):
                flagged.add(f.target)
                assert _resolved(cfg, f) == f.value, (row.topic, f)
    changed = {("train", k) for k, x in cfg.to_dict().items() if k not in ("net", "loss") and x != base.to_dict()[k]}
    changed |= {("loss", k) for k in cfg.loss} | {("net", k) for k in cfg.net}
    assert changed <= flagged
    # the paper's reading of the variant's own networks and loss is the variant: only the training switches differ
    if v != "sfmlearner": assert cfg.variant_spec() == base.variant_spec()


def test_defaults_unchanged_and_the_docstring_names_the_exceptions():
    d = TrainConfig()
    assert (d.augment, d.footage, d.precision, d.lr, d.size, d.batch_size, d.epochs) == (True, "auto", "auto", 2e-4, (128, 416), 4, 26)
    differ = {k for k, x in TrainConfig.paper().to_dict().items() if k not in ("net", "loss") and x != d.to_dict()[k]}
    doc = " ".join(TrainConfig.__doc__.split())
    assert differ == set(re.findall(r"`(\w+)`", re.search(r"except (.*?)\. ", doc).group(1))) == {"augment", "footage", "precision"}


def test_paper_settings_refuse_what_is_not_the_paper():
    named = r"'final\+'.*" + ", ".join(PAPER_VARIANTS)               # the error names the variant and the paper's ones
    with pytest.raises(ValueError, match=named): paper_settings("final+")
    with pytest.raises(ValueError, match=named): TrainConfig.paper(variant="final+")


def test_overrides_win_and_merge():
    c = TrainConfig.paper(data="d", lr=1e-3, net={"width": 0.25}, loss={"lambda_smooth": 0.1})
    assert (c.data, c.lr, c.net["width"], c.net["batch_norm"], c.loss["lambda_smooth"], c.loss["reg_warmup_steps"]) == \
        ("d", 1e-3, 0.25, True, 0.1, 0)


@pytest.mark.parametrize("v", ["final", "sfmlearner", "no-epi"])
def test_cli_paper_is_trainconfig_paper(v):
    assert config_from_args(["--paper", "--variant", v, "--data", "d"]) == TrainConfig.paper(variant=v, data="d")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        config_from_args(["--paper", "--variant", v, "--print-config"])
    assert TrainConfig.from_dict(json.loads(out.getvalue())) == TrainConfig.paper(variant=v)


def test_cli_flags_over_paper_and_paper_over_a_config(tmp_path):
    c = config_from_args(["--paper", "--steps", "100", "--net", "width=0.5", "--augment"])
    assert (c.steps, c.net["width"], c.augment, c.precision) == (100, 0.5, True, "fp32")
    p = tmp_path / "c.json"
    p.write_text(json.dumps(TrainConfig(data="x", lr=1e-3, variant="single-view", loss={"reg_warmup_steps": 300}).to_dict()))
    c = config_from_args(["--config", str(p), "--paper"])
    assert (c.data, c.variant, c.lr, c.loss["reg_warmup_steps"]) == ("x", "single-view", 2e-4, 0)


def test_paper_commands_are_flags_of_their_commands():
    assert paper_commands() == ["epipolar-sfm fivepoint --method ransac", "epipolar-sfm prepare --no-motion-plan",
                                "epipolar-sfm predict --fill-movers off", "epipolar-sfm eval-depth --fill-movers off",
                                "epipolar-sfm eval-depth --valid-mask off"]


@pytest.mark.skipif(repo_root() is None or not (repo_root() / "results").is_dir(), reason="no results/ in this checkout")
def test_every_measure_reads_from_its_file():
    assert measure_problems() == []
    for row in DEVIATIONS:
        for m in row.measured: assert read_measure(m) == read_measure(m)          # a number, not NaN


def test_read_measure_picks_rows_and_keys(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results/a.csv").write_text("name,seed,abs_rel\nfinal,0,0.25\nfinal,1,0.35\nno-epi,0,0.5\n")
    (tmp_path / "results/b.json").write_text(json.dumps({"x": {"y.z": [1, 2.5]}}))
    assert read_measure(Measure("m", "results/a.csv", "abs_rel", (("name", "final"),)), tmp_path) == pytest.approx(0.3)
    assert read_measure(Measure("m", "results/a.csv", "abs_rel", (("name", "final"), ("seed", 1))), tmp_path) == 0.35
    assert read_measure(Measure("m", "results/b.json", keys=("x", "y.z", 1)), tmp_path) == 2.5
    with pytest.raises(KeyError, match="no row"): read_measure(Measure("m", "results/a.csv", "abs_rel", (("name", "x"),)), tmp_path)
    with pytest.raises(KeyError, match="no key"): read_measure(Measure("m", "results/b.json", keys=("x", "w")), tmp_path)
    with pytest.raises(FileNotFoundError, match="results/c.csv"): read_measure(Measure("m", "results/c.csv", "abs_rel"), tmp_path)


@pytest.mark.skipif(paper_latex() is None, reason="the paper's LaTeX (shared/seed/) is absent")
def test_quotes_are_verbatim():
    assert quote_problems() == []


def test_table_has_one_cell_per_column():
    lines = deviations_markdown().splitlines()
    assert len(lines) == len(DEVIATIONS) + 2
    assert {len(re.findall(r"(?<!\\)\|", l)) for l in lines} == {8}
    assert all(r.topic in md for r, md in zip(DEVIATIONS, lines[2:]))


def test_rows_are_complete():
    for r in DEVIATIONS:
        assert r.topic and r.paper and r.code and r.why, r
        assert not r.measured or r.effect, r.topic
        assert all(isinstance(f, Flag) for f in (*r.restore, *r.other)) and all(isinstance(m, Measure) for m in r.measured)
    assert {f.name for f in dataclasses.fields(Deviation)} >= {"paper", "code", "why", "restore", "measured"}
