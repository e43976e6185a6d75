"""Every `epipolar-sfm` subcommand against a table of bad input: one clear line, never a traceback.

Each row of `CASES` runs `epipolar-sfm ARGV...` in a fresh scratch folder (as `cli.main` in a process forked from
one interpreter that imported every subcommand once, two at a time: see `ZYGOTE`; rows with `real=True` as a fresh
`python -m epipolar_sfm.studies.cli`) and asserts

* the exit status `rc`: 1 failure (bad input or environment), 2 usage (a bad flag), 0 where the command must
  warn and go on (a truncated frame, a corrupt cache that it rebuilds);
* no "Traceback" in stderr (tracebacks are for bugs, or for `--debug`);
* every string of `says` in stderr: the culprit (the file, folder or flag) and what is wrong with it;
* for a non-zero exit: at most two lines besides warnings, `usage: ...` and `epipolar-sfm CMD: ...`.

How to extend it (a new subcommand, or a new mistake a user makes), add a `Case` to `CASES`:

    Case("train: data folder missing", ["train", "--data", "{t}/nope", "--out", "{t}/run"], 1, ["{t}/nope"]),
    Case("eval-depth: cache cut short", ["eval-depth", "{t}/run", "--data", "{t}/odo"], 0, ["essential_"],
         setup=lambda t: (odometry(t), cache(t), truncate(t / "odo/sequences/00/essential_image_2_full.npz"))),

* `argv`: the arguments after `epipolar-sfm`; `{t}` is the case's scratch folder (also the working directory).
* `setup(t)`: builds the bad input in `t` with the helpers below: `odometry(t)` (a KITTI odometry tree `t/odo`,
  8 frames of 64x208, calibration, poses), `frames(t)` (a folder `t/frames` of 8 frames, no K), `cache(t)` (the
  five-point cache of `t/odo` as `prepare --size 64 208` builds it), `truncate(path)`, `flip(path)` (corrupt the
  middle bytes), `afile(t)` (a regular FILE `t/afile`: `{t}/afile/sub` cannot be created, not even by root,
  which chmod does not stop).
* `check(t, result)`: optional further assertions (e.g. that the cache was rebuilt).

Keep rows cheap (they run in parallel; the whole file stays under a minute): tiny data, `--workers 0`.
`test_every_command_has_a_case` fails when a subcommand has no row: add rows with the command.
A subcommand raises ValueError / OSError (FileNotFoundError, PermissionError, ...) for bad input, with a message
that starts with the file or argument; `cli.main` prints it as one line (see its docstring).
"""
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from epipolar_sfm.studies.cli import COMMANDS, INTERRUPTED, main
from epipolar_sfm.core import fixture

HW = (64, 208)
P = ["--size", "64", "208", "--workers", "0", "--no-progress"]            # prepare
FP = ["--size", "64", "208", "--workers", "0", "--quiet"]                 # fivepoint
S = ["--sequences", "1", "--frames", "3", "--size", "32x104", "--quiet"]  # synth
CACHE = "odo/sequences/00/essential_image_2_full.npz"        # prepare: E at the frames' resolution (64x208)
CACHE_FP = "odo/sequences/00/essential_image_2_208x64.npz"    # fivepoint --size 64 208


# ----------------------------------------------------------------------------------------------------------------
# builders of (bad) input
_WORLD = {}


def _world() -> Path:
    "12 frames of the synthetic street at 64x208 (KITTI odometry layout), rendered once per test session."
    if "root" not in _WORLD:
        import tempfile
        from epipolar_sfm.synthetic import make_synthetic_dataset
        root = Path(tempfile.mkdtemp(prefix="epipolar_sfm_test_errors_")) / "world"
        make_synthetic_dataset(root, 1, 12, size=HW, seed=4, progress=False)
        _WORLD["root"] = root
    return _WORLD["root"]


def _frame(i, hw=HW):
    img = cv2.imread(str(_world() / "sequences/00/image_2" / f"{i:06d}.png"))
    return img if hw == HW else cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)


def odometry(t: Path, n=8, name="odo") -> Path:
    "A KITTI odometry tree t/name: sequences/00/image_2/%06d.png (n frames of 64x208), calib.txt, poses/00.txt."
    src, d = _world(), t / name / "sequences" / "00"
    (d / "image_2").mkdir(parents=True)
    for i in range(n): shutil.copy(src / "sequences/00/image_2" / f"{i:06d}.png", d / "image_2" / f"{i:06d}.png")
    shutil.copy(src / "sequences/00/calib.txt", d / "calib.txt")
    (t / name / "poses").mkdir()
    (t / name / "poses" / "00.txt").write_text("".join((src / "poses/00.txt").read_text().splitlines(keepends=True)[:n]))
    return t / name


def frames(t: Path, n=8, ext="png") -> Path:
    "A folder t/frames of n frames f000.EXT... (no intrinsics)."
    d = t / "frames"; d.mkdir()
    for i in range(n): cv2.imwrite(str(d / f"f{i:03d}.{ext}"), _frame(i))
    return d


def cache(t: Path, **kw):
    "The five-point cache of t/odo (at the frames' 64x208, as prepare builds it) with prepare's pairs (kw: other settings, e.g. threshold=2.0)."
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.prepare import build_cache
    return build_cache(KittiOdometry(t / "odo").sequences[0], size=None, train_size=HW, workers=0, progress=False, **kw)


def truncate(path: Path, keep: float = 0.5):
    b = Path(path).read_bytes(); Path(path).write_bytes(b[: int(len(b) * keep)])


def flip(path: Path, n: int = 64):
    "Corrupt n bytes in the middle of a file (a zip member's CRC no longer matches)."
    b = bytearray(Path(path).read_bytes()); m = len(b) // 2
    b[m:m + n] = bytes(x ^ 0xFF for x in b[m:m + n]); Path(path).write_bytes(bytes(b))


def afile(t: Path) -> Path:
    (t / "afile").write_text("a regular file, so that afile/sub cannot be created (not even by root)\n"); return t / "afile"


def write(path: Path, data):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_bytes(data) if isinstance(data, bytes) else Path(path).write_text(data)


def _set_version(path: Path, v: int):
    z = dict(np.load(path)); z["format_version"] = np.int64(v)
    with open(path, "wb") as f: np.savez(f, **z)


def _half_built_cache(t: Path):
    "prepare's cache of t/odo stopped by a full disk after two chunks, then the second chunk cut short."
    from unittest import mock
    real, calls = np.savez, []
    def full(f, **a):
        calls.append(1)
        if len(calls) > 2: raise OSError(errno.ENOSPC, "No space left on device")
        return real(f, **a)
    with mock.patch.object(np, "savez", full), pytest.raises(OSError):
        cache(t)
    truncate(t / (CACHE + ".parts") / "chunk_000001.npz", 0.3)


def _cache_ok(t: Path, pairs_ok=None):
    def check(t, r):
        from epipolar_sfm.essential_cache import load_essential_cache
        c = load_essential_cache(t / CACHE)
        assert len(c) == 12
        if pairs_ok is not None: assert int(c.ok.sum()) == pairs_ok, c.summary()
    return check


def _bad_frame_pairs(t, r):
    from epipolar_sfm.essential_cache import load_essential_cache
    c = load_essential_cache(t / CACHE)
    for (a, b), res in c.items():                  # the pairs of frame 3 fail because of it, and only those
        assert res.reason.startswith("bad frame") == (3 in (a, b)), (a, b, res.reason)
        if 3 in (a, b): assert "000003.png" in res.reason


@dataclass
class Case:
    name: str                              # "COMMAND: what is wrong"
    argv: list                             # after `epipolar-sfm`; "{t}" = the scratch folder
    rc: int                                # expected exit status
    says: list = field(default_factory=list)   # strings stderr must contain ("{t}" filled in)
    setup: Callable | None = None          # setup(t) builds the bad input
    check: Callable | None = None          # check(t, result) asserts more
    real: bool = False                     # run as a fresh `python -m epipolar_sfm.studies.cli` (else forked, see `results`)


CASES = [
    Case("cli: unknown command", ["frobnicate"], 2, ["epipolar-sfm: unknown command 'frobnicate'"], real=True),
    Case("cli: --debug anywhere is not a flag of the subcommand", ["prepare", "{t}/nope", "--debug"], 1,
         ["Traceback", "epipolar-sfm prepare: {t}/nope: dataset folder not found"]),

    # ---- prepare
    Case("prepare: missing folder", ["prepare", "{t}/nonexistent/kitti"], 1, ["epipolar-sfm prepare: {t}/nonexistent/kitti: dataset folder not found"],
         real=True),
    Case("prepare: unknown layout", ["prepare", "{t}/empty"], 1, ["{t}/empty: unknown dataset layout"],
         setup=lambda t: (t / "empty").mkdir()),
    Case("prepare: wrong --layout", ["prepare", "{t}/odo", "--layout", "raw"], 1, ["{t}/odo: not a KITTI raw layout"],
         setup=odometry),
    Case("prepare: calib.txt with a short P0", ["prepare", "{t}/odo", *P], 1, ["{t}/odo/sequences/00/calib.txt: P0 has 3 numbers, expected 12"],
         setup=lambda t: (odometry(t), write(t / "odo/sequences/00/calib.txt", "P0: 1 2 3\nP2: 1 2 3 4 5 6 7 8 9 10 11 12\n"))),
    Case("prepare: calib.txt that is binary junk", ["prepare", "{t}/odo", *P], 1, ["{t}/odo/sequences/00/calib.txt, line 1: expected 'key: numbers'"],
         setup=lambda t: (odometry(t), write(t / "odo/sequences/00/calib.txt", bytes(range(256)) * 8))),
    Case("prepare: calib.txt missing", ["prepare", "{t}/odo", *P], 1, ["{t}/odo/sequences/00/calib.txt: calibration file not found"],
         setup=lambda t: (odometry(t), (t / "odo/sequences/00/calib.txt").unlink())),
    Case("prepare: poses file with 3 numbers a line", ["prepare", "{t}/odo", *P], 1, ["{t}/odo/poses/00.txt: expected 12 numbers per line"],
         setup=lambda t: (odometry(t), write(t / "odo/poses/00.txt", "1 2 3\n" * 8))),
    Case("prepare: poses file of another length", ["prepare", "{t}/odo", *P], 1, ["{t}/odo/poses/00.txt: 5 poses for 8 frames"],
         setup=lambda t: (odometry(t), write(t / "odo/poses/00.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n" * 5))),
    Case("prepare: a truncated PNG frame fails its pairs, the run goes on", ["prepare", "{t}/odo", *P], 0,
         ["warning:", "{t}/odo/sequences/00/image_2/000003.png: not a readable image (truncated PNG"],
         setup=lambda t: (odometry(t), truncate(t / "odo/sequences/00/image_2/000003.png")), check=_bad_frame_pairs),
    Case("prepare: a truncated JPEG frame in a folder of frames", ["prepare", "{t}/frames", "--K", "150", "150", "103.5", "31.5", *P], 0,
         ["warning:", "{t}/frames/f003.jpg: not a readable image (truncated JPEG"],
         setup=lambda t: (frames(t, ext="jpg"), truncate(t / "frames/f003.jpg", 0.6))),
    Case("prepare: frames of different sizes (odometry)", ["prepare", "{t}/odo", *P], 1,
         ["{t}/odo/sequences/00/image_2/000005.png: a 104x32 frame in a sequence of 208x64 frames"],
         setup=lambda t: (odometry(t), cv2.imwrite(str(t / "odo/sequences/00/image_2/000005.png"), _frame(5, (32, 104))))),
    Case("prepare: frames of different sizes (folder)", ["prepare", "{t}/frames", "--K", "150", "150", "103.5", "31.5", *P], 1,
         ["{t}/frames/f002.png: a 104x32 frame in a sequence of 208x64 frames"],
         setup=lambda t: (frames(t), cv2.imwrite(str(t / "frames/f002.png"), _frame(2, (32, 104))))),
    Case("prepare: a folder of frames without K", ["prepare", "{t}/frames", *P], 1, ["{t}/frames: no intrinsics", "--K fx fy cx cy"],
         setup=frames),
    Case("prepare: K of another resolution", ["prepare", "{t}/frames", "--K", "700", "700", "600", "180", *P], 1,
         ["{t}/frames: K's principal point", "outside the 208x64 frames"], setup=frames),
    Case("prepare: malformed K.txt", ["prepare", "{t}/frames", *P], 1, ["{t}/frames/K.txt: expected 'fx fy cx cy'"],
         setup=lambda t: (frames(t), write(t / "frames/K.txt", "150 150\n"))),
    Case("prepare: --K for a KITTI layout", ["prepare", "{t}/odo", "--K", "1", "1", "1", "1"], 2, ["--K: only for a folder of frames", "odometry"],
         setup=odometry),
    Case("prepare: --K with fx = 0", ["prepare", "{t}/frames", "--K", "0", "150", "100", "30"], 2, ["--K: expected FX FY CX CY"], setup=frames),
    Case("prepare: --K with two numbers", ["prepare", "{t}/frames", "--K", "1", "2"], 2, ["argument --K: expected 4 arguments"]),
    Case("prepare: a cache cut short is rebuilt", ["prepare", "{t}/odo", *P], 0,
         ["warning: {t}/" + CACHE + ": unreadable five-point cache", "BadZipFile"],
         setup=lambda t: (odometry(t), cache(t), truncate(t / CACHE)), check=_cache_ok(None)),
    Case("prepare: a cache with a bad CRC is rebuilt", ["prepare", "{t}/odo", *P], 0, ["{t}/" + CACHE + ": unreadable five-point cache"],
         setup=lambda t: (odometry(t), cache(t), flip(t / CACHE)), check=_cache_ok(None)),
    Case("prepare: a cache of another version is rebuilt", ["prepare", "{t}/odo", *P], 0,
         ["{t}/" + CACHE + ": unreadable five-point cache (cache format_version 0"],
         setup=lambda t: (odometry(t), cache(t), _set_version(t / CACHE, 0)), check=_cache_ok(None)),
    Case("prepare: a cache of other settings is kept without --overwrite", ["prepare", "{t}/odo", *P], 1,
         ["{t}/" + CACHE + ": exists and was built with other settings (est.threshold: 2.0 -> 0.5)", "--overwrite"],
         setup=lambda t: (odometry(t), cache(t, threshold=2.0))),
    Case("prepare: --overwrite replaces it", ["prepare", "{t}/odo", "--overwrite", *P], 0, [],
         setup=lambda t: (odometry(t), cache(t, threshold=2.0)), check=_cache_ok(None)),
    Case("prepare: a chunk cut short is computed again", ["prepare", "{t}/odo", *P], 0,
         ["unreadable chunk file(s) removed", "chunk_000001.npz"], setup=lambda t: (odometry(t), _half_built_cache(t)), check=_cache_ok(None)),
    Case("prepare: --resized-out that cannot be created", ["prepare", "{t}/odo", "--resized-out", "{t}/afile/sub", *P], 1,
         ["{t}/afile/sub: cannot create the output folder (--resized-out) ({t}/afile is a file, not a folder)"],
         setup=lambda t: (odometry(t), afile(t))),
    Case("prepare: --size with one number", ["prepare", "{t}/odo", "--size", "64"], 2, ["argument --size: expected 2 arguments"]),
    Case("prepare: --size too small", ["prepare", "{t}/odo", "--size", "4", "4"], 2, ["--size: expected H W of at least 8"]),
    Case("prepare: unknown flag", ["prepare", "{t}/odo", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
    Case("prepare: --fivepoint-size with three numbers", ["prepare", "{t}/odo", "--fivepoint-size", "1", "2", "3"], 2,
         ["--fivepoint-size: expected auto, full, train or H W (pixels), got 1 2 3"]),
    Case("prepare: --max-stride 0", ["prepare", "{t}/odo", "--max-stride", "0"], 2, ["max_stride: expected an integer >= 1, got 0"]),
    Case("prepare: --min-flow -1", ["prepare", "{t}/odo", "--min-flow", "-1"], 2, ["min_flow: expected >= 0 pixels, got -1.0"]),

    # ---- fivepoint
    Case("fivepoint: missing folder", ["fivepoint", "{t}/nope"], 1, ["epipolar-sfm fivepoint: {t}/nope: no such folder"]),
    Case("fivepoint: no sequences", ["fivepoint", "{t}/empty"], 1, ["{t}/empty: no KITTI odometry sequence"],
         setup=lambda t: (t / "empty").mkdir()),
    Case("fivepoint: --sequences not there", ["fivepoint", "{t}/odo", "--sequences", "99", *FP], 1, ["no KITTI odometry sequence named 99"],
         setup=odometry),
    Case("fivepoint: malformed calib.txt", ["fivepoint", "{t}/odo", *FP], 1, ["{t}/odo/sequences/00/calib.txt, line 1: expected 'key: numbers'"],
         setup=lambda t: (odometry(t), write(t / "odo/sequences/00/calib.txt", "P0 1 2 3\n"))),
    Case("fivepoint: a truncated frame fails its pairs", ["fivepoint", "{t}/odo", *FP], 0, ["000003.png: not a readable image (truncated PNG"],
         setup=lambda t: (odometry(t), truncate(t / "odo/sequences/00/image_2/000003.png"))),
    Case("fivepoint: a cache cut short is rebuilt", ["fivepoint", "{t}/odo", *FP], 0, ["{t}/" + CACHE_FP + ": unreadable five-point cache"],
         setup=lambda t: (odometry(t), _fp_cache(t), truncate(t / CACHE_FP))),
    Case("fivepoint: a cache of another version is rebuilt", ["fivepoint", "{t}/odo", *FP], 0, ["cache format_version 7"],
         setup=lambda t: (odometry(t), _fp_cache(t), _set_version(t / CACHE_FP, 7))),
    Case("fivepoint: a cache of other settings is kept without --overwrite", ["fivepoint", "{t}/odo", "--threshold", "1", *FP], 1,
         ["{t}/" + CACHE_FP + ": exists and was built with other settings (est.threshold: 0.5 -> 1.0)", "--overwrite"],
         setup=lambda t: (odometry(t), _fp_cache(t))),
    Case("fivepoint: --out-dir that cannot be created", ["fivepoint", "{t}/odo", "--out-dir", "{t}/afile/sub", *FP], 1,
         ["{t}/afile/sub: cannot create the output folder (--out-dir)", "afile is a file"], setup=lambda t: (odometry(t), afile(t))),
    Case("fivepoint: --offsets 0", ["fivepoint", "{t}/odo", "--offsets", "0"], 2, ["--offsets: expected non-zero offsets"]),
    Case("fivepoint: --camera image_9", ["fivepoint", "{t}/odo", "--camera", "image_9"], 2, ["argument --camera: invalid choice: 'image_9'"]),

    # ---- synth
    Case("synth: --out that cannot be created", ["synth", "--out", "{t}/afile/sub", *S], 1,
         ["epipolar-sfm synth: {t}/afile/sub: cannot create the output folder ({t}/afile is a file, not a folder)"], setup=afile, real=True),
    Case("synth: --out is a file", ["synth", "--out", "{t}/afile", *S], 2, ["--out (out: expected a folder, got the file {t}/afile)"], setup=afile),
    Case("synth: --size big", ["synth", "--out", "{t}/s", "--size", "big"], 2, ["argument --size: expected HxW"]),
    Case("synth: --frames 0", ["synth", "--out", "{t}/s", "--frames", "0"], 2, ["--frames (n_frames: expected an integer in [1, 1000000], got 0)"]),
    Case("synth: --workers 0", ["synth", "--out", "{t}/s", "--workers", "0"], 2, ["--workers (workers: expected an integer"]),
    Case("synth: another dataset in --out", ["synth", "--out", "{t}/syn", "--seed", "2", *S], 1,
         ["{t}/syn: holds a synthetic dataset made with other settings", "--overwrite"],
         setup=lambda t: _synth(t / "syn", seed=1)),
    Case("synth: synthetic.json that is junk", ["synth", "--out", "{t}/syn", *S], 1, ["{t}/syn/synthetic.json: unreadable"],
         setup=lambda t: write(t / "syn/synthetic.json", "{not json")),

    # ---- demo, readme, docs
    Case("demo: --out that cannot be created", ["demo", "--quick", "--out", "{t}/afile/sub"], 1,
         ["{t}/afile/sub/data/world-0-train: cannot create the output folder", "afile is a file"], setup=afile),
    Case("demo: --minutes x", ["demo", "--minutes", "x"], 2, ["argument --minutes: invalid float value: 'x'"]),
    Case("demo: --minutes 0", ["demo", "--minutes", "0"], 2, ["--minutes: expected a positive number"]),
    Case("readme: --root that is not a checkout", ["readme", "--root", "{t}/nope"], 1, ["root: expected a checkout with settings.ini, got {t}/nope"]),
    Case("readme: unknown flag", ["readme", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
    Case("docs: --root that is not a checkout", ["docs", "--root", "{t}/nope"], 1, ["root: expected a checkout with settings.ini, got {t}/nope"]),

    # ---- train, predict, eval-depth, eval-pose (their own stages; more rows belong with them)
    Case("train: missing data folder", ["train", "--data", "{t}/nope", "--out", "{t}/run", "--steps", "1"], 1, ["{t}/nope"]),
    Case("train: --config that is not JSON", ["train", "--config", "{t}/bad.json"], 1, ["{t}/bad.json: not valid JSON"],
         setup=lambda t: write(t / "bad.json", "{steps: 3")),
    Case("train: --resume of a folder without a run", ["train", "--resume", "{t}/nope"], 1, ["{t}/nope/config.json"]),
    Case("train: --steps abc", ["train", "--steps", "abc"], 2, ["argument --steps"]),
    Case("predict: missing checkpoint", ["predict", "{t}/nope.pt", "{t}/a.png", "{t}/b.png", "--out", "{t}/o"], 1, ["{t}/nope.pt"]),
    Case("predict: a checkpoint that is junk", ["predict", "{t}/junk.pt", "{t}/a.png", "{t}/b.png", "--out", "{t}/o"], 1,
         ["{t}/junk.pt: not a readable checkpoint"], setup=lambda t: write(t / "junk.pt", b"\x00junk" * 100)),
    Case("predict: --every 0", ["predict", "x", "y", "--every", "0", "--out", "o"], 2, ["--every"]),
    Case("refine: missing run", ["refine", "{t}/nope", "{t}/frames"], 1, ["{t}/nope/config.json: refine expects a run folder"]),
    Case("refine: a run without checkpoints", ["refine", "{t}/run", "{t}/frames"], 1,
         ["{t}/run: no checkpoint in this folder (expected checkpoints/best.pt or checkpoints/last.pt)"],
         setup=lambda t: write(t / "run/config.json", "{}")),
    Case("refine: --steps 0", ["refine", "r", "d", "--steps", "0"], 2, ["--steps: expected 1 or more, got 0"]),
    Case("export: missing run", ["export", "{t}/nope", "--out", "{t}/d.onnx"], 1, ["{t}/nope: no such checkpoint file or run folder"]),
    Case("export: a checkpoint that is junk", ["export", "{t}/junk.pt", "--out", "{t}/d.onnx"], 1,
         ["{t}/junk.pt: not a readable checkpoint"], setup=lambda t: write(t / "junk.pt", b"\x00junk" * 100)),
    Case("export: --out of an unknown format", ["export", "{t}/junk.pt", "--out", "{t}/d.bin"], 1,
         ["out: cannot tell the format from 'd.bin'", "--format onnx|torchscript"], setup=lambda t: write(t / "junk.pt", b"\x00junk" * 100)),
    Case("export: --net disp", ["export", "x", "--out", "d.onnx", "--net", "disp"], 2, ["argument --net: invalid choice: 'disp'"]),
    Case("export: --batch 0", ["export", "x", "--out", "d.onnx", "--batch", "0"], 2, ["--batch: expected a batch size >= 1"]),
    Case("eval-depth: missing checkpoint", ["eval-depth", "{t}/nope.pt", "--data", "{t}/odo", "--no-progress"], 1, ["{t}/nope.pt"],
         setup=odometry),
    Case("eval-depth: --data missing", ["eval-depth", "x"], 2, ["the following arguments are required: --data"]),
    Case("eval-pose: missing checkpoint and data", ["eval-pose", "{t}/nope.pt", "--data", "{t}/nope", "--no-progress"], 1, ["{t}/nope"]),
    Case("eval-pose: --data missing", ["eval-pose", "x"], 2, ["the following arguments are required: --data"]),
    Case("tables: --out missing", ["tables"], 2, ["the following arguments are required: --out"]),
    Case("tables: a run folder that is not there", ["tables", "--runs", "{t}/norun", "--out", "{t}/tab"], 1, ["{t}/norun: no such run folder"]),
    Case("ablation: unknown --preset", ["ablation", "--preset", "bogus"], 2, ["argument --preset: invalid choice: 'bogus'"]),
    Case("ablation: unknown --only entry", ["ablation", "--only", "nosuch", "--out", "{t}/abl", "--steps", "1", "--no-progress"], 1,
         ["--only: unknown study entries ['nosuch']"]),
]


def _fp_cache(t: Path):
    "The cache that `fivepoint t/odo --size 64 208` builds (all adjacent pairs, both directions)."
    from epipolar_sfm.essential_cache import build_odometry_cache
    build_odometry_cache(t / "odo" / "sequences" / "00", size=HW, workers=0, progress=False)


def _synth(out: Path, seed=0, frames_=3):
    from epipolar_sfm.synthetic import make_synthetic_dataset
    make_synthetic_dataset(out, 1, frames_, size=(32, 104), seed=seed, progress=False)


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "EPIPOLAR_SFM_DEBUG"}
    env.update(OMP_NUM_THREADS="1", **extra)
    return env


def cli(argv, cwd, timeout=240, **kw):
    return subprocess.run([sys.executable, "-m", "epipolar_sfm.studies.cli", *map(str, argv)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=_env(), **kw)


# A fresh interpreter spends 1-3 s importing torch before it reads its arguments (more on this shared 2-core
# machine), which would make the table take minutes. So the rows run in processes forked from one interpreter
# that has imported every subcommand's module once: each child sets its working directory, environment, stdout
# and stderr, and runs `cli.main(argv)` as `python -m epipolar_sfm.studies.cli` does (an uncaught exception prints its
# traceback and exits 1). Rows with `real=True` (and the tests further down) run the real command line.
ZYGOTE = textwrap.dedent(r"""
    import importlib, json, os, sys, traceback
    import epipolar_sfm.studies.cli as cli
    for mod, _, _ in cli.COMMANDS.values():
        try: importlib.import_module(mod)
        except Exception: pass
    reqs = [json.loads(line) for line in sys.stdin]
    def child(req):
        os.chdir(req["cwd"])
        for fd, path in ((1, req["out"]), (2, req["err"])):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644); os.dup2(f, fd); os.close(f)
        os.environ.clear(); os.environ.update(req["env"])
        sys.argv = ["epipolar-sfm", *req["argv"]]
        try: rc = cli.main(req["argv"])
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) or e.code is None else (print(e.code, file=sys.stderr) or 1)
        except BaseException:
            traceback.print_exc(); rc = 1
        sys.stdout.flush(); sys.stderr.flush()
        os._exit(0 if rc is None else int(rc) & 0xFF)      # no interpreter teardown (a second of torch's)
    import time
    running, k, n = {}, 0, int(sys.argv[1])
    while k < len(reqs) or running:
        while k < len(reqs) and len(running) < n:
            pid = os.fork()
            if pid == 0: child(reqs[k])
            running[pid] = (reqs[k]["id"], time.time()); k += 1
        pid, status = os.wait()
        i, t0 = running.pop(pid)
        print(json.dumps(dict(id=i, rc=os.waitstatus_to_exitcode(status), seconds=round(time.time() - t0, 2))), flush=True)
""")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    "Run every case once: {name: (scratch folder, CompletedProcess)}."
    assert len({c.name for c in CASES}) == len(CASES), "case names must be unique"
    folders, t_setup = [], time.time()
    for k, case in enumerate(CASES):                   # setups one after another (some patch numpy for a moment)
        t = tmp_path_factory.mktemp(f"case{k:02d}")
        if case.setup: case.setup(t)
        folders.append(t)
    logs = tmp_path_factory.mktemp("logs")
    reqs = [dict(id=k, argv=[a.format(t=folders[k]) for a in c.argv], cwd=str(folders[k]), env=_env(),
                 out=str(logs / f"{k}.out"), err=str(logs / f"{k}.err")) for k, c in enumerate(CASES) if not c.real]
    t0 = time.time()
    z = subprocess.run([sys.executable, "-c", ZYGOTE, "2"], input="".join(json.dumps(r) + "\n" for r in reqs),
                       capture_output=True, text=True, timeout=600, env=_env())
    assert z.returncode == 0, z.stderr[-3000:]
    print(f"setup {t0 - t_setup:.1f} s, {len(reqs)} forked rows {time.time() - t0:.1f} s")
    done = list(map(json.loads, z.stdout.split("\n")[:-1]))
    rcs = {d["id"]: d["rc"] for d in done}
    for d in sorted(done, key=lambda d: -d["seconds"])[:5]: print(f"{d['seconds']:6.2f} s  {CASES[d['id']].name}")
    out = {}
    for r in reqs:
        k = r["id"]
        out[CASES[k].name] = (folders[k], subprocess.CompletedProcess(r["argv"], rcs[k], Path(r["out"]).read_text(),
                                                                      Path(r["err"]).read_text()))
    t1 = time.time()
    for k, c in enumerate(CASES):
        if c.real: out[c.name] = (folders[k], cli([a.format(t=folders[k]) for a in c.argv], folders[k]))
    print(f"real rows {time.time() - t1:.1f} s")
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_gets_one_clear_line(case, results):
    t, r = results[case.name]
    err = r.stderr
    assert r.returncode == case.rc, f"exit {r.returncode}, expected {case.rc}\nstdout: {r.stdout[-1500:]}\nstderr: {err[-3000:]}"
    if "--debug" not in case.argv: assert "Traceback" not in err, err[-3000:]
    for s in case.says:
        assert s.format(t=t) in err, f"{s.format(t=t)!r} not in stderr:\n{err[-3000:]}"
    if case.rc != 0 and "--debug" not in case.argv:          # the message is one line (argparse: usage + error)
        lines = [l for l in err.splitlines() if l.strip() and not l.startswith(("usage:", "  warnings.warn"))]
        assert len(lines) <= 2 and all(l.startswith("epipolar-sfm") for l in lines), err
    if case.check: case.check(t, r)


def test_every_command_has_a_case():
    "A subcommand without a row in CASES: add rows for it (see the docstring at the top of this file)."
    covered = {c.argv[0] for c in CASES}
    missing = [c for c in COMMANDS if c not in covered]
    assert not missing, f"subcommands without bad-input cases in tests/test_errors.py: {missing}"


# ----------------------------------------------------------------------------------------------------------------
# main: debug switch, genuine bugs, exit statuses (in-process: fast)
def test_debug_env_and_bugs(monkeypatch, capsys):
    import epipolar_sfm.studies.cli as cli_mod
    def buggy(argv): return {}["no such key"]
    def bad(argv): raise ValueError("x.txt: expected 3 numbers, got 2\n(more)")
    def full(argv): raise OSError(errno.ENOSPC, "cannot write (No space left on device)", "/data/a.npz")
    def ctrl_c(argv): raise KeyboardInterrupt
    fns = dict(buggy=buggy, bad=bad, full=full, ctrl_c=ctrl_c)
    for name, fn in fns.items(): monkeypatch.setitem(cli_mod.COMMANDS, name, ("x", "y", "z"))
    monkeypatch.setattr(cli_mod, "_resolve", lambda name: fns.get(name))
    monkeypatch.delenv("EPIPOLAR_SFM_DEBUG", raising=False)
    with pytest.raises(KeyError): main(["buggy"])                   # a bug keeps its traceback
    assert main(["bad"]) == 1
    assert capsys.readouterr().err == "epipolar-sfm bad: x.txt: expected 3 numbers, got 2 (more)\n"
    assert main(["full"]) == 1
    assert capsys.readouterr().err == "epipolar-sfm full: /data/a.npz: cannot write (No space left on device)\n"
    assert main(["ctrl_c"]) == 130
    assert capsys.readouterr().err == f"epipolar-sfm ctrl_c: {INTERRUPTED}\n"
    monkeypatch.setenv("EPIPOLAR_SFM_DEBUG", "1")
    assert main(["bad"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ValueError: x.txt" in err and err.endswith("epipolar-sfm bad: x.txt: expected 3 numbers, got 2 (more)\n")


def test_python_dash_m_runs_main(tmp_path):
    r = cli(["--version"], tmp_path)
    import epipolar_sfm
    assert r.returncode == 0 and r.stdout.strip() == epipolar_sfm.__version__


# ----------------------------------------------------------------------------------------------------------------
# a full disk (ENOSPC from the writer): no partial file under its name, finished work kept, the path named
def _tree(root: Path):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_full_disk_in_prepare(tmp_path, monkeypatch, capsys):
    from unittest import mock
    from epipolar_sfm.essential_cache import load_essential_cache
    ref, t = odometry(tmp_path / "r"), odometry(tmp_path / "t")
    assert main(["prepare", str(ref), *P]) == 0
    real, calls = np.savez, []
    def full(f, **a):                       # the third chunk finds the disk full after writing a part of itself
        calls.append(1)
        if len(calls) <= 2: return real(f, **a)
        f.write(b"PK\x03\x04 a part of a chunk"); raise OSError(errno.ENOSPC, "No space left on device")
    capsys.readouterr()
    with mock.patch.object(np, "savez", full):
        assert main(["prepare", str(t), *P]) == 1
    err = capsys.readouterr().err
    name = "essential_image_2_full.npz"                            # prepare: E at the frames' size (64x208)
    parts = t / "sequences/00" / f"{name}.parts"
    assert err == f"epipolar-sfm prepare: {parts / 'chunk_000002.npz'}: cannot write (No space left on device)\n", err
    assert sorted(p.name for p in parts.iterdir()) == ["chunk_000000.npz", "chunk_000001.npz", "config.json"]
    assert not (t / "sequences/00/essential_image_2_full.npz").exists()
    assert main(["prepare", str(t), *P]) == 0                      # the disk has room again: it resumes
    a, b = (load_essential_cache(x / "sequences/00" / name) for x in (ref, t))
    for k in ("pairs", "ok", "E", "R", "t", "inliers", "n_matches"): np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_full_disk_in_synth(tmp_path, capsys):
    from unittest import mock
    argv = ["--sequences", "1", "--frames", "4", "--size", "32x104", "--quiet"]
    assert main(["synth", "--out", str(tmp_path / "ref"), *argv]) == 0
    real, calls = Path.write_bytes, []
    def full(self, data):
        calls.append(1)
        if len(calls) <= 8: return real(self, data)
        real(self, data[: len(data) // 3]); raise OSError(errno.ENOSPC, "No space left on device")
    capsys.readouterr()
    out = tmp_path / "out"
    with mock.patch.object(Path, "write_bytes", full):
        assert main(["synth", "--out", str(out), *argv]) == 1
    err = capsys.readouterr().err
    assert err == f"epipolar-sfm synth: {out / 'sequences/00/moving/000001.png'}: cannot write (No space left on device)\n", err
    got, ref = _tree(out), _tree(tmp_path / "ref")
    assert "sequences/00/moving/000001.png" not in got and not [k for k in got if "/." in k]    # no partial file, no temporary
    assert "sequences/00/image_2/000000.png" in got and "sequences/00/image_2/000001.png" not in got
    assert all(got[k] == ref[k] for k in got if k != "synthetic.json")                          # what is there is whole
    assert main(["synth", "--out", str(out), *argv]) == 0
    assert _tree(out) == ref


# ----------------------------------------------------------------------------------------------------------------
# Ctrl-C: exit 130 with the resume hint, finished items kept; the same command completes, identical to a clean run
SLOW = textwrap.dedent("""
    import time, cv2                      # slows every frame down (in every process), so that Ctrl-C lands mid-run
    _cvt, _enc = cv2.cvtColor, cv2.imencode
    def cvtColor(*a, **k): time.sleep(0.12); return _cvt(*a, **k)
    def imencode(*a, **k): time.sleep(0.06); return _enc(*a, **k)
    cv2.cvtColor, cv2.imencode = cvtColor, imencode
""")


def slow(tmp: Path) -> Path:
    (tmp / "slow").mkdir(exist_ok=True); return tmp / "slow"


def _interrupt(argv, cwd, done: Callable, whole_group: bool, slow_dir: Path, timeout=120):
    "Start `epipolar-sfm ARGV` slowed down, wait until done() is true, send SIGINT (to its process group: Ctrl-C)."
    (slow_dir / "sitecustomize.py").write_text(SLOW)
    env = _env(PYTHONPATH=os.pathsep.join([str(slow_dir), *filter(None, [os.environ.get("PYTHONPATH")])]))
    p = subprocess.Popen([sys.executable, "-m", "epipolar_sfm.studies.cli", *map(str, argv)], cwd=cwd, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                         # a runner that starts the suite in the background (`cmd &` in a script) hands its children
                         # SIGINT ignored, and Python then never raises KeyboardInterrupt: give the child Ctrl-C back
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    try:
        while time.time() - t0 < timeout and p.poll() is None and not done(): time.sleep(0.01)
        assert p.poll() is None, "finished before it could be interrupted: " + p.stderr.read()[-2000:]
        os.killpg(p.pid, signal.SIGINT) if whole_group else p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None: os.killpg(p.pid, signal.SIGKILL); p.wait()
    return p.returncode, out, err


@pytest.mark.parametrize("workers", ["1", "0"])
def test_ctrl_c_in_prepare_and_fivepoint(tmp_path, workers):
    "prepare with a worker process (Ctrl-C to the whole group, as a terminal does), fivepoint in this process."
    from epipolar_sfm.essential_cache import load_essential_cache
    cmd = "prepare" if workers == "1" else "fivepoint"
    quiet = "--no-progress" if cmd == "prepare" else "--quiet"
    argv = lambda root, w=workers: [cmd, str(root), "--size", "64", "208", "--workers", w, quiet]
    ref, t = odometry(tmp_path / "r", n=12), odometry(tmp_path / "t", n=12)
    assert main(argv(ref, "0")) == 0                                # uninterrupted, in this process
    name = "essential_image_2_full.npz" if cmd == "prepare" else "essential_image_2_208x64.npz"    # prepare: E at the frames' size
    parts = t / "sequences/00" / f"{name}.parts"
    rc, out, err = _interrupt(argv(t), tmp_path, lambda: len(list(parts.glob("chunk_*.npz"))) >= 1, workers == "1", slow(tmp_path))
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == f"epipolar-sfm {cmd}: {INTERRUPTED}" and "Traceback" not in err, err
    kept = {p.name: p.read_bytes() for p in parts.glob("chunk_*.npz")}
    assert kept and not (t / "sequences/00" / name).exists()
    assert not list(parts.glob(".*"))                               # no temporaries left behind
    r = cli(argv(t), tmp_path)
    assert r.returncode == 0, r.stderr
    a, b = (load_essential_cache(x / "sequences/00" / name) for x in (ref, t))
    for k in ("pairs", "ok", "E", "R", "t", "inliers", "n_matches"): np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.reason == b.reason


def test_ctrl_c_in_synth(tmp_path):
    argv = lambda out: ["synth", "--out", out, "--sequences", "1", "--frames", "12", "--size", "32x104", "--quiet"]
    assert main([str(a) for a in argv(tmp_path / "ref")]) == 0                                 # uninterrupted, in this process
    out = tmp_path / "out"
    rc, _, err = _interrupt(argv(out), tmp_path, lambda: len(list((out / "sequences/00/image_2").glob("*.png"))) >= 3, True, slow(tmp_path))
    assert rc == 130 and err.strip().splitlines()[-1] == f"epipolar-sfm synth: {INTERRUPTED}" and "Traceback" not in err, err
    got, ref = _tree(out), _tree(tmp_path / "ref")
    n_kept = len([k for k in got if "image_2/" in k])
    assert 3 <= n_kept < 12 and all(got[k] == ref[k] for k in got)     # every frame kept is whole
    r = cli(argv(out), tmp_path)
    assert r.returncode == 0 and f"{12 - n_kept} frames written, {n_kept} already there" in r.stdout, r.stdout + r.stderr
    assert _tree(out) == ref


# ----------------------------------------------------------------------------------------------------------------
# worker processes that cannot start: a plain script without the main guard, spawn start method
UNGUARDED = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from epipolar_sfm.essential_cache import build_essential_cache, odometry_intrinsics, snippet_pairs
    from epipolar_sfm.synthetic import make_synthetic_dataset
    seq, out = Path(sys.argv[1]), Path(sys.argv[2])      # no `if __name__ == "__main__":` on purpose
    frames = sorted((seq / "image_2").glob("*.png"))
    c = build_essential_cache(frames, odometry_intrinsics(seq, "image_2"), snippet_pairs(len(frames), (1,)),
                              out / "c.npz", size=(64, 208), workers=2, progress=False, mp_context="spawn")
    s = make_synthetic_dataset(out / "syn", 1, 3, size=(32, 104), workers=2, progress=False)
    print(json.dumps(dict(E=c.E.tolist(), ok=c.ok.tolist(), written=s["written"])))
""")


def test_script_without_main_guard(tmp_path):
    from epipolar_sfm.essential_cache import build_essential_cache, odometry_intrinsics, snippet_pairs
    seq = odometry(tmp_path) / "sequences" / "00"
    (tmp_path / "script.py").write_text(UNGUARDED)
    r = subprocess.run([sys.executable, str(tmp_path / "script.py"), str(seq), str(tmp_path / "out")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300, env=_env())
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and "RuntimeError" not in r.stderr, r.stderr[-3000:]
    warns = [l for l in r.stderr.splitlines() if "UserWarning" in l]
    assert len(warns) == 1, r.stderr                       # one warning for both functions: the verdict is kept
    assert "worker processes cannot start" in warns[0] and "script.py" in warns[0] and '__name__ == "__main__"' in warns[0]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    frames = sorted((seq / "image_2").glob("*.png"))
    ref = build_essential_cache(frames, odometry_intrinsics(seq, "image_2"), snippet_pairs(len(frames), (1,)),
                                tmp_path / "ref.npz", size=(64, 208), workers=0, progress=False)
    np.testing.assert_array_equal(np.array(res["ok"]), ref.ok); np.testing.assert_array_equal(np.array(res["E"]), ref.E)
    assert ref.ok.sum() >= 5 and res["written"] == 3


# ----------------------------------------------------------------------------------------------------------------
# a folder of your own frames trains like KITTI (real frames of the fixture, with the K of its calib.txt)
ODO = fixture("kitti_odometry")


@pytest.mark.skipif(ODO is None, reason="shared/fixtures/kitti_odometry is absent")
def test_prepare_a_folder_of_frames(tmp_path):
    from epipolar_sfm.data import FrameFolder, SnippetDataset
    from epipolar_sfm.kitti import read_odometry_calib
    K = read_odometry_calib(ODO / "sequences/06/calib.txt")["P0"][:, :3]
    d = tmp_path / "clip"; d.mkdir()
    for i, f in enumerate(sorted((ODO / "sequences/06/image_0").glob("*.png"))[:5]): shutil.copy(f, d / f"{i:04d}.png")
    r = cli(["prepare", d], tmp_path)
    assert r.returncode == 1 and "--K fx fy cx cy" in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = cli(["prepare", d, "--K", *(f"{x:.6f}" for x in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])), "--workers", "0", "--no-progress"], tmp_path)
    assert r.returncode == 0 and "6/6 pairs ok" in r.stdout, r.stdout + r.stderr
    ds = SnippetDataset(FrameFolder(d))
    assert len(ds) == 3 and ds[0]["E_ok"].all() and tuple(ds[0]["srcs"].shape) == (2, 3, 128, 416)
