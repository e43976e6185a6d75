"Every notebook renders as documentation (nbdev's processing + nbconvert), as `epipolar-sfm docs` and Quarto need."
import warnings

import pytest

pytest.importorskip("nbconvert")


def test_every_notebook_renders(tmp_path):
    from epipolar_sfm.core import repo_root
    from epipolar_sfm.docs import build_docs
    root = repo_root()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        pages = build_docs(root, tmp_path)
    n_nbs = len([p for p in (root / "nbs").rglob("*.ipynb") if not p.name.startswith((".", "_"))])
    assert len(pages) == n_nbs
    # nbdev runs cells that mix imports with other code while rendering: keep imports in cells of their own
    mixed = [str(x.message).splitlines()[0] for x in w if "imports and other code" in str(x.message)]
    assert not mixed, mixed
    html = (tmp_path / "00_geometry.html").read_text()
    assert "inverse_warp" in html and "Inverse warping" in html
