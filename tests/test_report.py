"""The project speaks of itself, and its numbers stand in one place: no session or issue numbers or temp paths in what
users read; the README's and the report's tables are what the report's code renders from `results/`."""
import json
import re
from pathlib import Path

import pytest

from epipolar_sfm.core import repo_root

ROOT = repo_root(Path(__file__).parent)
JOURNAL = re.compile(r"[Ss]essions? #?\d|[Ii]ssues? #?\d|/tmp/")


def _notebooks():
    return sorted(p for p in (ROOT / "nbs").rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)


def _hits(name, text):
    return [f"{name}: ...{text[max(m.start() - 50, 0):m.end() + 30]!r}..." for m in JOURNAL.finditer(text)]


def test_no_session_issue_or_temp_paths_in_what_users_read():
    "README.md, every notebook's markdown, the package and bench/ state findings as they stand."
    bad = _hits("README.md", (ROOT / "README.md").read_text(encoding="utf-8"))
    for nb in _notebooks():
        for i, c in enumerate(json.loads(nb.read_text(encoding="utf-8"))["cells"]):
            if c["cell_type"] == "markdown": bad += _hits(f"{nb.relative_to(ROOT)} cell {i}", "".join(c["source"]))
    for f in sorted((ROOT / "epipolar_sfm").glob("*.py")) + sorted((ROOT / "bench").glob("*.py")):
        bad += _hits(str(f.relative_to(ROOT)), f.read_text(encoding="utf-8"))
    assert not bad, "\n".join(bad[:20])


def test_the_journal_check_finds_what_it_is_for():
    for s in ("as in session 4", "Sessions 3-7", "issue 18's target", "see /tmp/probe"): assert JOURNAL.search(s), s
    for s in ("the session ends", "an issue with the data", "tmp/", "a 2-core machine"): assert not JOURNAL.search(s), s


def _markdown_outputs(nb: Path) -> list:
    out = []
    for c in json.loads(nb.read_text(encoding="utf-8"))["cells"]:
        for o in c.get("outputs", []):
            md = o.get("data", {}).get("text/markdown")
            if md is not None: out.append("".join(md) if isinstance(md, list) else md)
    return out


def test_report_tables_are_what_its_code_renders_from_results():
    from epipolar_sfm.studies import report
    shown = _markdown_outputs(ROOT / "nbs" / "46_report.ipynb")
    assert report.claim_markdown() in shown, "the report's claim table is not what claim_table renders from results/"
    assert report.provenance_markdown() in shown, "the report's provenance table is not what meta.json says"
    for f in report.studies():
        md = report.study_markdown(f)
        assert any(md in s for s in shown), f"{f.relative_to(ROOT)}: the report shows another table than its results render"


def test_readme_tables_are_what_the_report_renders():
    from epipolar_sfm.studies import report
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    index = _markdown_outputs(ROOT / "nbs" / "index.ipynb")
    for name, md in (("status", report.status_markdown()), ("demo", report.demo_markdown())):
        assert md in index, f"nbs/index.ipynb: its saved {name} table is not what the report renders now (rerun it)"
        assert md.strip() in readme, f"README.md: the {name} table is not what the report renders (epipolar-sfm readme)"


def test_committed_study_tables_are_what_the_report_renders():
    "Each study's ablation_table.md + claims.md (or real_table.md) in results/ is the report's rendering of its CSVs."
    from epipolar_sfm.studies import report
    for f in report.studies():
        committed = "".join((f / x).read_text(encoding="utf-8") + ("\n" if x == "ablation_table.md" and (f / "claims.md").exists() else "")
                            for x in ("ablation_table.md", "claims.md", "real_table.md") if (f / x).exists())
        assert committed == report.study_markdown(f), f"{f.relative_to(ROOT)}: its .md tables disagree with its results.csv"


def test_readme_is_a_front_page():
    "The status box (every claim's verdict and the claims not measurable here) within the first 60 lines, a link to the report."
    from epipolar_sfm.studies import report
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 230, f"README.md has {len(lines)} lines: results belong in the report"
    status = report.status_markdown().strip()
    assert status in text, "README.md: no status box"
    end = text[:text.index(status)].count("\n") + status.count("\n") + 1
    assert end <= 60, f"README.md: the status box ends at line {end}, beyond the first 60"
    assert re.search(r"\]\(nbs/\d+\w*_report\.ipynb\)", text), "README.md: no link to the report's notebook"


def test_readme_kitti_figures_are_the_kitti_size_study():
    "README's *Training on KITTI* figures (hours, pairs, disk, memory) are what results/kitti-size measures and extrapolates."
    import pandas as pd
    from epipolar_sfm.studies import report
    folder = ROOT / "results" / "kitti-size"
    if not (folder / "stages.csv").is_file(): pytest.skip("no results/kitti-size")
    e = report.kitti_size_extrapolation(pd.read_csv(folder / "stages.csv", dtype=str))
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Training on KITTI"):text.index("\n## ", text.index("## Training on KITTI") + 1)]
    assert f"about {e['hours'][2]:.1f} h on 2 cores" in section and f"about {e['hours'][16]:.1f} h on 16" in section
    assert f"about {round(e['pairs'] / 500) * 500:,} five-point pairs" in section
    assert f"about {e['disk_gb']:.0f} GB" in section and f"about {e['peak_rss_mb'] / 1024:.1f} GB of memory" in section
    assert (f"measured at 100%" if e["fraction"] == 1 else f"from {100 * e['fraction']:g}%") in section
