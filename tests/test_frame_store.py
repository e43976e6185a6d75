"""An unreadable frame in a KITTI raw tree, from `epipolar-sfm prepare` to the training samples.

`prepare` warns and goes on; the frame is left out of the frame store (`frame_store.write_frame_store`: no file under its
name, never an empty one); `SnippetDataset` skips every snippet that holds it, with a warning naming the original
file, and returns the others: with the store or reading the originals, with explicit `targets=` or without. A store
holding empty files (put there by hand below) loads the same way, and the next `prepare` repairs it. The files of
the store get the mode of any file a user makes (0o666 less the umask), so that one user's prepared dataset can be
read by another.

A drive too short for a snippet that holds no target of the split (an Eigen test drive) is passed over.

The raw tree is `data.make_raw_tree` (the official layout, 8 random frames of 80x24 per drive), trained at 48x16
with every snippet at stride 1 (`--no-motion-plan`: random frames have no measurable motion). Drive 0001's frames
1..7 are Eigen-Zhou training targets, so its snippets have targets 1..6; frame 4 is cut short, so targets 3, 4, 5
are skipped and 1, 2, 6 returned.
"""
import contextlib
import io
import os
import stat
import warnings
from pathlib import Path

import pytest

from epipolar_sfm.studies.cli import main
from epipolar_sfm.core import atomic_write_bytes
from epipolar_sfm.data import KittiRaw, SnippetDataset, collate_snippets, make_raw_tree
from epipolar_sfm.frame_store import frame_store_dir, write_frame_store

SIZE = (16, 48)
DRIVE = "2011_09_26_drive_0001_sync"
PREPARE = ["--size", str(SIZE[0]), str(SIZE[1]), "--no-motion-plan", "--workers", "0", "--no-progress"]
EXPECT = {1: True, 2: True, 3: False, 4: False, 5: False, 6: True}    # target: returned (False: skipped, holds frame 4)


def run_quietly(fn, *args, **kw):
    "`fn(*args, **kw)`: (its result, its stderr, the messages of the warnings it gave)."
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err), \
            warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = fn(*args, **kw)
    return out, err.getvalue(), [str(x.message) for x in w]


def prepare(root: Path):
    "`epipolar-sfm prepare ROOT` as the command line runs it: (exit status, stderr)."
    rc, err, _ = run_quietly(main, ["prepare", str(root), *PREPARE])
    return rc, err


@pytest.fixture
def tree(tmp_path):
    "(raw root, the cut-short frame) of a fabricated raw tree, prepared."
    root = make_raw_tree(tmp_path / "raw", n=8, hw=(24, 80))
    bad = root / "2011_09_26" / DRIVE / "image_02" / "data" / "0000000004.png"
    bad.write_bytes(bad.read_bytes()[:60])
    rc, err = prepare(root)
    assert rc == 0, err
    assert "Traceback" not in err, err
    assert f"{bad}: not a readable image (truncated PNG" in err and "left out of the resized frames" in err, err
    return root, bad


def store_of(root: Path) -> Path:
    raw = KittiRaw(root, drives=[DRIVE])
    return frame_store_dir(raw.sequences[0], SIZE)


def load(ds):
    "{target: returned?} of every snippet of `ds`, and the warnings."
    got, _, w = run_quietly(lambda: [ds[k] for k in range(len(ds))])
    for s in got:
        if s is not None: assert s["tgt"].shape == (3, *SIZE) and s["srcs"].shape == (2, 3, *SIZE)
    return {t: s is not None for (_, t, _), s in zip(ds.items, got)}, w, got


def test_prepare_leaves_the_unreadable_frame_out_of_the_store(tree):
    root, bad = tree
    store = store_of(root)
    assert (store / "index.json").is_file()
    assert sorted(p.name for p in store.glob("*.png")) == [f"{i:06d}.png" for i in range(8) if i != 4]
    assert [p.name for p in store.parent.parent.rglob("*") if p.is_file() and p.stat().st_size == 0] == []


@pytest.mark.parametrize("store", [True, False], ids=["frame-store", "originals"])
@pytest.mark.parametrize("explicit_targets", [True, False], ids=["targets", "all-snippets"])
def test_training_skips_the_snippets_of_the_unreadable_frame(tree, store, explicit_targets):
    root, bad = tree
    if explicit_targets:
        raw = KittiRaw(root)
        ds = SnippetDataset(raw, targets=raw.targets("eigen_zhou_train"), size=SIZE, store=store)
    else:
        ds = SnippetDataset(KittiRaw(root, drives=[DRIVE]), size=SIZE, store=store)   # the test scene has no cache
    assert (ds.stores[0] is not None) == store
    ok, w, got = load(ds)
    assert ok == EXPECT
    assert len(w) == 3 and all("skipping snippet" in m and f"{bad}: not a readable image (truncated PNG" in m for m in w), w
    assert collate_snippets(got)["tgt"].shape == (3, 3, *SIZE)              # the batch keeps the three others


def test_empty_files_in_the_store_are_read_from_the_originals_or_skipped(tree):
    root, bad = tree
    store = store_of(root)
    (store / "000002.png").write_bytes(b"")                                  # a good frame's file, emptied
    (store / "000004.png").write_bytes(b"")                                  # the unreadable frame, as an empty file
    raw = KittiRaw(root)
    ok, w, _ = load(SnippetDataset(raw, targets=raw.targets("eigen_zhou_train"), size=SIZE))
    assert ok == EXPECT and len(w) == 3, w
    rc, err = prepare(root)                                                  # writes the good frame again
    assert rc == 0 and "Traceback" not in err, err
    assert (store / "000002.png").stat().st_size > 0 and not (store / "000004.png").exists()


@pytest.mark.skipif(os.name != "posix", reason="file modes are POSIX")
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_respect_the_umask(tmp_path, umask, mode):
    root = make_raw_tree(tmp_path / "raw", n=4, hw=(24, 80))
    old = os.umask(umask)
    try:
        d = write_frame_store(KittiRaw(root, drives=[DRIVE]).sequences[0], SIZE, progress=False)
        p = atomic_write_bytes(tmp_path / "x.bin", b"x")
    finally:
        os.umask(old)
    files = sorted(d.iterdir())
    assert [f.name for f in files] == ["000000.png", "000001.png", "000002.png", "000003.png", "index.json"]
    assert {f.name: stat.S_IMODE(f.stat().st_mode) for f in [*files, p]} == {f.name: mode for f in [*files, p]}


def test_a_short_drive_without_targets_is_passed_over(tree):
    root, bad = tree
    test_drive = root / "2011_09_26" / "2011_09_26_drive_0002_sync" / "image_02" / "data"
    for f in sorted(test_drive.glob("*.png"))[2:]: f.unlink()             # the test drive keeps 2 frames
    raw = KittiRaw(root)
    assert [len(s) for s in raw.sequences] == [8, 2]
    ds = SnippetDataset(raw, targets=raw.targets("eigen_zhou_train"), size=SIZE)
    ok, w, _ = load(ds)
    assert ok == EXPECT and len(w) == 3, w
    assert ds.caches[1] is None                                             # the short drive: no cache needed either
    with pytest.raises(ValueError, match="drive_0002_sync/image_02 has 2 frames, fewer than a 3-frame snippet"):
        SnippetDataset(raw, size=SIZE)                                      # every drive used: the short one is an error
