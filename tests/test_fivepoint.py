"""Cross-cutting tests of the five-point cache (`essential_cache`): kill a build halfway and resume, the CLI, bad input."""
import os
import platform
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm import essential_cache as ec
from epipolar_sfm.core import fixture
from epipolar_sfm.essential_cache import (build_essential_cache, cli_fivepoint, load_essential_cache, odometry_intrinsics,
                                          snippet_pairs)

SEQ = fixture("kitti_odometry", "sequences", "06")
needs_fixture = pytest.mark.skipif(SEQ is None, reason="shared/fixtures/kitti_odometry is absent")
ARRAYS = ("pairs", "ok", "E", "R", "t", "inliers", "n_matches")

BUILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    from epipolar_sfm.essential_cache import build_essential_cache, odometry_intrinsics, snippet_pairs
    if __name__ == "__main__":                 # worker processes import this script: the usual guard
        seq, out, n = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
        frames = sorted((seq / "image_0").glob("*.png"))[:n]
        build_essential_cache(frames, odometry_intrinsics(seq), snippet_pairs(len(frames), (-1, 1)), out,
                              workers=1, chunk_size=1, progress=False)
""")


N_FRAMES = 16                                                  # of the fixture's 51: 15 adjacent pairs


def _build(tmp: Path, out: Path) -> subprocess.Popen:
    script = tmp / "build.py"
    script.write_text(BUILD)
    return subprocess.Popen([sys.executable, str(script), str(SEQ), str(out), str(N_FRAMES)], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@needs_fixture
def test_kill_halfway_and_resume(tmp_path, monkeypatch):
    out = tmp_path / "killed" / "cache.npz"
    parts = out.with_name(out.name + ".parts")
    proc = _build(tmp_path, out)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None and len(list(parts.glob("chunk_*.npz"))) < 4:
            time.sleep(0.02)
    finally:
        if proc.poll() is None: os.killpg(proc.pid, signal.SIGKILL)      # the build and its worker
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the build finished (or failed) before it could be killed: " + \
        proc.stderr.read().decode()[-2000:]
    assert not out.exists()
    done_before = {p.name: p.stat().st_mtime_ns for p in parts.glob("chunk_*.npz")}
    n_units = N_FRAMES - 1                                     # adjacent pairs: one unordered pair per neighbour
    assert 4 <= len(done_before) < n_units

    frames = sorted((SEQ / "image_0").glob("*.png"))[:N_FRAMES]
    pairs = snippet_pairs(len(frames), (-1, 1))
    K = odometry_intrinsics(SEQ)
    seen = {}
    orig_read = ec.ChunkStore.read
    def spy(store):                                            # at assembly time, the old chunks are untouched
        for name, mtime in done_before.items(): seen[name] = (store.folder / name).stat().st_mtime_ns == mtime
        return orig_read(store)
    monkeypatch.setattr(ec.ChunkStore, "read", spy)
    resumed = build_essential_cache(frames, K, pairs, out, workers=1, chunk_size=1, progress=False)
    monkeypatch.undo()
    assert all(seen.values()) and len(seen) == len(done_before)
    assert resumed.stats["units_computed"] == n_units - len(done_before)
    assert resumed.stats["n_resumed"] == 2 * len(done_before)
    assert not parts.exists()

    full = build_essential_cache(frames, K, pairs, tmp_path / "full" / "cache.npz", workers=1, chunk_size=1,
                                 progress=False)
    assert full.stats["units_computed"] == n_units
    for k in ARRAYS:
        np.testing.assert_array_equal(getattr(resumed, k), getattr(full, k), err_msg=k)
    assert resumed.reason == full.reason and resumed.ok.all()

    again = build_essential_cache(frames, K, pairs, out, workers=1, chunk_size=1, progress=False)
    assert again.stats["n_computed"] == 0


@needs_fixture
def test_cli(tmp_path, capsys):
    args = [str(SEQ.parent.parent), "--camera", "image_0", "--offsets", "1", "--out-dir", str(tmp_path),
            "--workers", "2", "--quiet"]
    assert cli_fivepoint(args) == 0
    line = capsys.readouterr().out
    assert "50/50 pairs ok" in line and "50 computed" in line
    c = load_essential_cache(tmp_path / "06" / "essential_image_0_416x128.npz")
    assert len(c) == 50 and (0, 1) in c and (1, 0) not in c
    assert c.frame_path(0).samefile(SEQ / "image_0" / "000000.png")
    assert cli_fivepoint(args) == 0                            # second run: read back, nothing computed
    assert "0 computed" in capsys.readouterr().out
    assert cli_fivepoint(args[:-3] + ["--threshold", "2", "--quiet"]) == 1      # other settings, no --overwrite
    err = capsys.readouterr().err
    assert "exists and was built with other settings (est.threshold: 0.5 -> 2.0)" in err and "--overwrite" in err
    # one sequence folder works as DATA too; the console script dispatches to cli_fivepoint
    exe = shutil.which("epipolar-sfm") or str(Path(sys.executable).parent / "epipolar-sfm")
    if Path(exe).exists():
        r = subprocess.run([exe, "fivepoint", str(SEQ), "--camera", "image_0", "--offsets", "1", "--out-dir",
                            str(tmp_path / "x"), "--workers", "0", "--quiet"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert (tmp_path / "x" / "06" / "essential_image_0_416x128.npz").exists()


def test_cli_bad_input(tmp_path, capsys):
    "Bad input raises (FileNotFoundError / ValueError naming the path: `epipolar-sfm` prints one line); bad flags exit 2."
    with pytest.raises(FileNotFoundError, match="missing: no such folder"):
        cli_fivepoint([str(tmp_path / "missing")])
    with pytest.raises(ValueError, match="no KITTI odometry sequence"):
        cli_fivepoint([str(tmp_path)])
    with pytest.raises(SystemExit):
        cli_fivepoint(["--size", "128"])


def test_build_bad_input(tmp_path):
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    img = tmp_path / "a.png"
    import cv2
    cv2.imwrite(str(img), (np.random.default_rng(0).random((64, 96)) * 255).astype(np.uint8))
    frames = [img, img]
    with pytest.raises(ValueError, match="frames: expected a non-empty list"):
        build_essential_cache([], K, [(0, 1)], tmp_path / "c.npz")
    with pytest.raises(ValueError, match="K: expected shape"):
        build_essential_cache(frames, np.eye(2), [(0, 1)], tmp_path / "c.npz")
    with pytest.raises(ValueError, match="pairs: expected distinct indices"):
        build_essential_cache(frames, K, [(0, 0)], tmp_path / "c.npz")
    with pytest.raises(ValueError, match="pairs: expected distinct pairs"):
        build_essential_cache(frames, K, [(0, 1), (0, 1)], tmp_path / "c.npz")
    with pytest.raises(ValueError, match="size"):
        build_essential_cache(frames, K, [(0, 1)], tmp_path / "c.npz", size=(4, 4))
    with pytest.raises(ValueError, match="none of the first frames can be read"):
        build_essential_cache([tmp_path / "nope.png"] * 2, K, [(0, 1)], tmp_path / "c.npz")
    with pytest.raises(ValueError, match="offsets"):
        snippet_pairs(5, (0, 1))
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_essential_cache(tmp_path / "junk.npz")
    # identical frames are a bad pair, not an error: the cache records it
    c = build_essential_cache(frames, K, [(0, 1), (1, 0)], tmp_path / "c.npz", size=None, workers=0, progress=False)
    assert not c.ok.any() and c[(0, 1)].reason.startswith(("no motion", "too few"))
    assert sum(c.failures().values()) == 2


@needs_fixture
def test_workers_that_cannot_start_work_in_this_process(tmp_path):
    """A script without the __main__ guard (default start method, forkserver): the workers die at start; one
    warning says why, the cache is computed in the calling process, and no traceback is printed."""
    script = tmp_path / "unguarded.py"
    script.write_text(BUILD.replace('if __name__ == "__main__":', "if True:"))
    out = tmp_path / "cache.npz"
    r = subprocess.run([sys.executable, str(script), str(SEQ), str(out), "11"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and r.stderr.count("worker processes cannot start") == 1, r.stderr[-2000:]
    assert "unguarded.py again" in r.stderr and 'if __name__ == "__main__":' in r.stderr
    c = load_essential_cache(out)
    assert len(c) == 20 and c.ok.all()                         # 11 frames: 10 pairs, both directions


CRASHER = textwrap.dedent("""
    import os, pathlib
    _read = pathlib.Path.read_bytes
    def read_bytes(self):                      # a frame that kills the process that decodes it (kitti.read_image)
        if self.name == "crash.png": os._exit(3)
        return _read(self)
    pathlib.Path.read_bytes = read_bytes
""")

CRASH_BUILD = textwrap.dedent("""
    import json, shutil, sys
    from pathlib import Path
    from epipolar_sfm.essential_cache import build_essential_cache, odometry_intrinsics, snippet_pairs
    if __name__ == "__main__":
        seq, tmp = Path(sys.argv[1]), Path(sys.argv[2])
        frames = sorted((seq / "image_0").glob("*.png"))[:6]
        shutil.copy(frames[3], tmp / "crash.png"); frames[3] = tmp / "crash.png"
        c = build_essential_cache(frames, odometry_intrinsics(seq), snippet_pairs(6, (-1, 1)), tmp / "c.npz",
                                  workers=2, chunk_size=2, progress=False)
        print(json.dumps(dict(ok={f"{a},{b}": bool(c[(a, b)].ok) for a, b in c}, reason=dict(zip(map(str, c.pairs.tolist()), c.reason)),
                              n_crashed=c.stats["n_crashed"])))
""")


@needs_fixture
def test_a_pair_that_kills_its_worker_is_recorded(tmp_path):
    "A frame whose decoding kills the worker process: its pairs fail with a reason, every other pair is computed."
    (tmp_path / "sitecustomize.py").write_text(CRASHER)          # loaded by every process of the run
    (tmp_path / "build.py").write_text(CRASH_BUILD)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(Path(ec.__file__).parent.parent)]))
    r = subprocess.run([sys.executable, str(tmp_path / "build.py"), str(SEQ), str(tmp_path)], capture_output=True,
                       text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    import json
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for key, ok in res["ok"].items():
        assert ok == ("3" not in key.split(",")), (key, ok, res["reason"])
    assert all(v.startswith("worker crashed") for k, v in res["reason"].items() if "3" in k.strip("[]").split(", "))
    assert res["n_crashed"] == 2                                # the unordered pairs {2, 3} and {3, 4}


FAULTS = textwrap.dedent("""
    import resource, sys
    from epipolar_sfm import cache_executor
    if __name__ == "__main__":
        keep, frames = sys.argv[1] == "1", sys.argv[2:]
        if keep: cache_executor.keep_freed_memory()
        job = dict(image_size=None, size=(251, 832), est=dict(max_features=8000))
        cache_executor.detect_frames(dict(job, frames={0: frames[0]}))          # first frame: the buffers are new anyway
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for i in range(1, len(frames)): cache_executor.detect_frames(dict(job, frames={i: frames[i]}))
        print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / (len(frames) - 1))
""")


@needs_fixture
@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_workers_keep_freed_memory(tmp_path):
    """A worker's detection tasks, one frame each as the cache sends them: with `cache_executor.keep_freed_memory` (what every
    worker runs first) the next frame reuses the last one's memory, a few page faults per frame; with glibc's
    default the freed buffers go back to the system and every frame faults them in again."""
    frames = [str(f) for f in sorted((SEQ / "image_0").glob("*.png"))[:7]]
    (tmp_path / "faults.py").write_text(FAULTS)
    per_frame = {}
    for keep in ("0", "1"):
        r = subprocess.run([sys.executable, str(tmp_path / "faults.py"), keep, *frames], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        per_frame[keep] = float(r.stdout.split()[-1])
    assert per_frame["1"] < 1000 and per_frame["0"] > 10 * max(per_frame["1"], 1), per_frame
