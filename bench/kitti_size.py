"""KITTI at full size, rehearsed: a fabricated tree that holds every drive and frame the Eigen-Zhou and Eigen test
splits name and the odometry sequences 00-10 at their real lengths, and the cost of each stage of the pipeline
measured against the share of that work.

    python bench/kitti_size.py [--out runs/kitti-size/tree] [--fraction 1]           # fabricate the tree
    python bench/kitti_size.py --out DIR --drives 1 --frames 20                      # a tiny one (the tests)
    nice -n 15 python bench/kitti_size.py --measure --fraction 0.01 [--stages ...]    # what each stage costs
    python bench/kitti_size.py --measure --fraction 0.05 --root $KITTI_RAW --odometry-root $KITTI_ODOM   # real KITTI
    python bench/kitti_size.py --retime-footage      # prepare's footage measurement again, every share in one process

The tree (`--out`):
  raw/DATE/DATE_drive_XXXX_sync/image_02/data/%010d.png and image_03/data/: every drive of the Eigen-Zhou train and
      val lists and of the Eigen test files, with the frames 0 .. (largest index named + 1) (a real drive is
      contiguous, and the last target needs its next frame); velodyne_points/data/%010d.bin for the Eigen test frames;
      raw/DATE/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt: the real 2011_09_26 calibration
      (`shared/fixtures/kitti_raw_calib`), copied for each of the five dates (the other dates' own files differ a little)
  odometry/sequences/NN/image_0/%06d.png, calib.txt (the real P0/P1 of sequence 06), times.txt (10 Hz), and
      odometry/poses/NN.txt for NN = 00..10 with KITTI's frame counts (the devkit's ranges: 00 0-4540, ..., 08 1100-5170)
  .pool/: the only real bytes. Frames are hard links to it, cycled forward and back (0..P-1, P-2..1, 0, ...) so that
      any two consecutive frames are two real consecutive frames that move:
        raw:      the 50 real KITTI-360 frames (`kitti360_slice`, 1408x376) cropped to KITTI raw's 1242x375 (columns
                  72..1313, so that the principal point lies where P_rect_02 puts it in x; rows 0..374)
        odometry: the 51 real grey frames of odometry 06 (`kitti_odometry`, 1226x370); the poses are the real 06 poses
                  taken through the same cycle (the car drives the slice forward, then back), so frames and poses agree
        velodyne: no real scan .bin is among the fixtures, so the one scan is made from the KITTI-360 lidar depth PNG of
                  frame 3000: back-projected with the slice's K into its rectified camera, then moved into the
                  velodyne frame of the 2011_09_26 calibration (the inverse of R_rect_00 * T_velo_to_cam), so that the
                  raw reader's projection puts the points back in front of the camera (about 25k points; a real scan
                  holds about 120k, 1.9 MB)
      The page cache holds the whole pool: reading the fabricated originals is faster than reading a real 175 GB tree
      from disk. What prepare writes (the resized frames, the caches) is real bytes.

`--fraction F` takes a share F of the work: the training drives in a fixed mixed order (by a hash of their names), whole,
until they hold F of the split's frames (the last one cut to fit, at least 8 frames); F of the 697 test files, evenly
spaced (their drives up to the largest chosen index + 1); F of each odometry sequence (at least 10 frames). `--drives N
--frames M` instead: the first N training drives and the test files of the first N test drives, at most M frames each
(M per odometry sequence). `--root RAW` (and `--odometry-root ODOM`): the same selection made of symbolic links into a
real KITTI tree (calibration and poses copied), so that every stage runs on real data and writes nothing into it.

`--measure`: each stage runs as a subprocess (the one below it, `nice` inherited) on the tree of each fraction
(`--out` for 1, else `--out`-<F>pct); its wall time, peak RSS (of the process tree, polled with psutil every 0.2 s, and of
the largest single process, `getrusage(RUSAGE_CHILDREN).ru_maxrss` of a wrapper), the disk it wrote (du, hard links
once) and its cost per unit of work:
  fabricate         the tree itself, per frame linked
  prepare           `prepare RAW --split eigen_zhou_train --eigen-gt` (`prepare.cli_prepare`, its functions timed:
                    prepare:motion per frame, prepare:fivepoint per pair, prepare:footage per pair measured, prepare:store
                    per frame, prepare:eigen_gt per test image), per pair
  index             the training and validation datasets as `train` builds them (`train.build_datasets`), per snippet
  loader            the training DataLoader alone (`train.make_loader`), per batch (a step's worth)
  train             `train --steps N` (`final`, width --width, one run): start-up (until its clock starts) and per step
  eval_depth        `eval-depth` on the Eigen test files present, per test image
  prepare_odometry  `prepare --cache-at-full-resolution` on odometry 09 and 10 (a root of its own that links them:
                    prepare has no option to choose sequences), per pair
  eval_pose         `eval-pose --sequences 09 10`, per snippet
Writes results/kitti-size/stages.csv (a row per stage and fraction, kept across invocations), meta.json and cost.png
(cost per unit against the fraction), and flags a stage whose cost per unit grows by more than 1.3x from the smallest
to the largest fraction measured. Stage logs (every line with its time) go to runs/kitti-size/work-<F>pct/logs/. A row
is written as soon as its stage ends (a failed stage keeps the row measured before); prepare cleans its outputs first,
to be timed cold, unless an earlier run of it was interrupted (work-<F>pct/prepare.incomplete): then it resumes, keeping
the finished work, and its row says RESUMED.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from epipolar_sfm.core import atomic_path, atomic_write_text, fixture   # noqa: E402
from epipolar_sfm.data import split_lines                                # noqa: E402

ODOMETRY_FRAMES = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
                   "08": 4071, "09": 1591, "10": 1201}       # the devkit's ranges (08: 001100-005170)
CAMERAS = ("image_02", "image_03")
RAW_HW = (375, 1242)
CROP_X0 = 72                       # KITTI-360 cx 682.05 - KITTI raw P_rect_02 cx 609.56, rounded
SCAN_FRAME = "0000003000"
MIN_DRIVE_FRAMES, MIN_ODOMETRY_FRAMES = 8, 10
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")
STAGES = ("fabricate", "prepare", "index", "loader", "train", "train_resume", "eval_depth", "prepare_odometry", "eval_pose")
COLUMNS = ("stage", "fraction", "units", "wall_s", "peak_rss_mb", "disk_mb", "per_unit_s", "unit", "work_s",
           "startup_s", "max_proc_rss_mb", "cpu_s", "cpu_per_unit_s", "load_start", "load_end", "commit", "note")
GROWTH_FLAG = 1.3
MANIFEST = "kitti_size.json"


# ---------------------------------------------------------------------------------------------------------- the plan
@dataclass
class Plan:
    "What a tree holds: frames per raw drive ('DATE/DRIVE', both cameras), the Eigen test files, frames per odometry sequence."
    raw: dict
    test: list
    odometry: dict
    what: str

    @property
    def key(self) -> str:
        return hashlib.sha256(json.dumps([self.raw, self.test, self.odometry], sort_keys=True).encode()).hexdigest()[:16]

    def counts(self) -> dict:
        test_drives = {_drive_of(t) for t in self.test}
        return dict(train_drives=sum(d not in test_drives for d in self.raw), test_drives=len(test_drives),
                    raw_frames=sum(self.raw.values()), raw_images=len(CAMERAS) * sum(self.raw.values()),
                    test_files=len(self.test), scans=len(self.test), dates=len({d.split("/")[0] for d in self.raw}),
                    odometry_sequences=len(self.odometry), odometry_frames=sum(self.odometry.values()))


def _drive_of(test_file: str) -> str: return "/".join(test_file.split("/")[:2])


def split_frames() -> dict:
    "{'DATE/DRIVE': set of frame indices} named by the Eigen-Zhou train and val lists."
    named = {}
    for name in ("eigen_zhou_train", "eigen_zhou_val"):
        for line in split_lines(name):
            folder, frame, _ = line.split()
            named.setdefault(folder, set()).add(int(frame))
    return named


def make_plan(fraction: float = 1.0, drives: int | None = None, frames: int | None = None) -> Plan:
    "The `Plan` of a share `fraction` of the full tree, or of `drives` drives of at most `frames` frames (see the module doc)."
    if not (isinstance(fraction, (int, float)) and 0 < fraction <= 1):
        raise ValueError(f"--fraction: expected a share in (0, 1], e.g. 0.01 for 1%, got {fraction!r}")
    if drives is not None and not (isinstance(drives, int) and drives >= 1):
        raise ValueError(f"--drives: expected a number of drives >= 1, got {drives!r}")
    if frames is not None and not (isinstance(frames, int) and frames >= 3):
        raise ValueError(f"--frames: expected a number of frames >= 3 (one 3-frame snippet), got {frames!r}")
    if frames is not None and drives is None: raise ValueError("--frames: goes with --drives N")
    full = {d: max(v) + 2 for d, v in split_frames().items()}
    order = sorted(full, key=lambda d: hashlib.sha256(d.encode()).hexdigest())     # dates and lengths mixed
    raw = {}
    if drives is not None:
        for d in order[:drives]: raw[d] = min(frames or full[d], full[d])
    else:
        want, got = math.ceil(fraction * sum(full.values())), 0
        for d in order:
            if got >= want: break
            raw[d] = min(full[d], max(want - got, MIN_DRIVE_FRAMES)); got += raw[d]
    tests = split_lines("eigen_test")
    if drives is not None:
        keep = list(dict.fromkeys(_drive_of(t) for t in tests))[:drives]
        chosen = [t for t in tests if _drive_of(t) in keep]
    elif fraction >= 1: chosen = list(tests)
    else:
        k = max(1, round(fraction * len(tests)))
        chosen = [tests[i] for i in np.unique(np.linspace(0, len(tests) - 1, k).round().astype(int))]
    for t in chosen: raw[_drive_of(t)] = max(raw.get(_drive_of(t), 0), int(Path(t).stem) + 2)
    if frames is not None: odo = {s: min(frames, n) for s, n in ODOMETRY_FRAMES.items()}
    elif fraction >= 1: odo = dict(ODOMETRY_FRAMES)
    else: odo = {s: min(n, max(MIN_ODOMETRY_FRAMES, round(fraction * n))) for s, n in ODOMETRY_FRAMES.items()}
    what = f"{drives} drives of at most {frames or 'all'} frames" if drives is not None else f"fraction {fraction:g}"
    return Plan(raw, chosen, odo, what)


def pingpong(i: int, n: int) -> int:
    "Frame `i` of a drive cycled through a pool of `n` frames forward and back: 0..n-1, n-2..1, 0, ..."
    if n < 2: return 0
    p = 2 * (n - 1); j = i % p
    return j if j < n else p - j


# ---------------------------------------------------------------------------------------------------------- the pool
def _fixtures() -> dict:
    need = {"kitti360_slice": fixture("kitti360_slice"), "kitti_odometry": fixture("kitti_odometry"),
            "kitti_raw_calib": fixture("kitti_raw_calib", "2011_09_26")}
    missing = [k for k, v in need.items() if v is None]
    if missing:
        raise FileNotFoundError(f"shared/fixtures/{missing[0]}: not found (the real frames the tree links to); set "
                                "EPIPOLAR_SFM_SHARED to the shared/ folder, or pass --root with a real KITTI tree")
    return need


def make_scan(k360: Path, calib_dir: Path) -> np.ndarray:
    """(N, 4) float32 velodyne points from the KITTI-360 lidar depth PNG of frame `SCAN_FRAME`, in the velodyne frame of
    the raw calibration `calib_dir` (see the module doc); reflectance: the frame's grey level / 255."""
    import cv2
    from epipolar_sfm.kitti import read_depth_png, read_image, read_raw_calib
    z = read_depth_png(k360 / "depth" / f"{SCAN_FRAME}.png").astype(np.float64)
    fx, fy, cx, cy = (float(x) for x in (k360 / "K.txt").read_text().split())
    v, u = np.nonzero(z > 0)
    d = z[v, u]
    X = np.stack([(u - cx) / fx * d, (v - cy) / fy * d, d, np.ones_like(d)])           # rectified camera
    cal = read_raw_calib(calib_dir)
    R0 = np.eye(4); R0[:3, :3] = cal["R_rect_00"]
    Xv = np.linalg.solve(R0 @ cal["T_velo2cam"], X)[:3].T
    grey = cv2.cvtColor(read_image(k360 / "frames" / f"{SCAN_FRAME}.png"), cv2.COLOR_RGB2GRAY)[v, u] / 255.0
    return np.c_[Xv, grey].astype(np.float32)


def make_pool(pool: Path) -> dict:
    "The real bytes the fabricated frames link to (written once, atomically; kept): raw frames, odometry frames, one scan."
    import cv2
    fx = _fixtures()
    k360, odo = fx["kitti360_slice"], fx["kitti_odometry"]
    raw_dir, odo_dir = pool / "raw", pool / "odometry"
    raw_dir.mkdir(parents=True, exist_ok=True); odo_dir.mkdir(parents=True, exist_ok=True)
    raw = []
    for i, f in enumerate(sorted((k360 / "frames").glob("*.png"))):
        dst = raw_dir / f"{i:03d}.png"
        if not dst.is_file():
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None: raise ValueError(f"{f}: not a readable frame of the kitti360_slice fixture")
            crop = np.ascontiguousarray(img[:RAW_HW[0], CROP_X0:CROP_X0 + RAW_HW[1]])
            if crop.shape[:2] != RAW_HW: raise ValueError(f"{f}: expected at least 1314x375 pixels, got {img.shape[1]}x{img.shape[0]}")
            ok, png = cv2.imencode(".png", crop)
            with atomic_path(dst) as tmp: Path(tmp).write_bytes(png.tobytes())
        raw.append(dst)
    odo_frames = []
    for i, f in enumerate(sorted((odo / "sequences" / "06" / "image_0").glob("*.png"))):
        dst = odo_dir / f"{i:03d}.png"
        if not dst.is_file():
            with atomic_path(dst) as tmp: shutil.copyfile(f, tmp)
        odo_frames.append(dst)
    scan = pool / "velodyne.bin"
    if not scan.is_file():
        pts = make_scan(k360, fx["kitti_raw_calib"])
        with atomic_path(scan) as tmp: pts.tofile(tmp)
    from epipolar_sfm.kitti import read_poses
    poses = read_poses(odo / "poses" / "06.txt")
    if len(poses) != len(odo_frames): raise ValueError(f"{odo}: {len(poses)} poses for {len(odo_frames)} frames")
    return dict(raw=raw, odometry=odo_frames, scan=scan, poses=poses, calib_dir=fx["kitti_raw_calib"],
                odometry_calib=odo / "sequences" / "06" / "calib.txt")


# ---------------------------------------------------------------------------------------------------------- the tree
def _link(src: Path, dst: Path, symbolic: bool) -> bool:
    "Make `dst` a hard (or symbolic) link to `src`; False when it already was one. Atomic: a temporary name, then rename."
    if symbolic:
        if dst.is_symlink() and os.readlink(dst) == str(src): return False
    elif dst.exists() and os.path.samefile(src, dst): return False
    tmp = dst.with_name(f".{dst.name}.link")
    with contextlib.suppress(FileNotFoundError): tmp.unlink()
    try:
        os.symlink(src, tmp) if symbolic else os.link(src, tmp)
        os.replace(tmp, dst)
    except OSError as e:
        raise OSError(e.errno, f"cannot {'symbolically ' if symbolic else 'hard-'}link {src} here ({e.strerror})", str(dst)) from None
    return True


def _copy(src: Path, dst: Path):
    if dst.is_file() and dst.read_bytes() == src.read_bytes(): return
    with atomic_path(dst) as tmp: shutil.copyfile(src, tmp)


def disk_usage(*paths) -> dict:
    "{'bytes': allocated bytes, 'apparent': file sizes, 'files', 'links'} under `paths`, each inode once (du's rule)."
    seen, out = set(), dict(bytes=0, apparent=0, files=0, links=0)
    stack = [Path(p) for p in paths if Path(p).exists() or Path(p).is_symlink()]
    while stack:
        p = stack.pop()
        st = os.lstat(p)
        if p.is_dir() and not p.is_symlink():
            with os.scandir(p) as it: stack.extend(Path(e.path) for e in it)
        out["links"] += 1
        if (st.st_dev, st.st_ino) in seen: continue
        seen.add((st.st_dev, st.st_ino))
        out["bytes"] += st.st_blocks * 512; out["apparent"] += st.st_size; out["files"] += 1
    return out


def _real_frames(root: Path, date: str, drive: str, cam: str) -> list:
    return sorted((root / date / drive / cam / "data").glob("*.png"))


def fabricate(out, plan: Plan, root=None, odometry_root=None, overwrite: bool = False, say=print) -> dict:
    """Write the tree of `plan` at `out` (see the module doc): hard links to the pool, or, with `root` /
    `odometry_root`, symbolic links into a real KITTI raw / odometry tree. Resumable (what is linked stays linked); the
    manifest `out/kitti_size.json`, written last, says what the tree holds. Returns the manifest."""
    from epipolar_sfm.kitti import read_poses, write_poses
    out = Path(out)
    man_path = out / MANIFEST
    if man_path.is_file():
        man = json.loads(man_path.read_text())
        same_src = man.get("root") == (str(root) if root else None) and \
            man.get("odometry_root") == (str(odometry_root) if odometry_root else None)
        if man.get("key") != plan.key or not same_src:
            if not overwrite:
                raise ValueError(f"--out: {out} holds another tree ({man.get('what')}, made from "
                                 f"{man.get('root') or 'the pool'}); pass --overwrite to replace it, or another --out")
            shutil.rmtree(out)
        elif man.get("complete"):
            say(f"{out}: up to date ({man['what']})"); return man
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"--out: {out} exists and is not a tree this script wrote (no {MANIFEST}); give an empty or new folder")
    t0 = time.perf_counter()
    symbolic = root is not None
    pool = None if root is not None and odometry_root is not None else make_pool(out / ".pool")
    n_new = n_links = 0
    missing = []
    raw_out = out / "raw"
    for d, n in plan.raw.items():
        date, drive = d.split("/")
        for cam in CAMERAS:
            dd = raw_out / date / drive / cam / "data"
            dd.mkdir(parents=True, exist_ok=True)
            real = _real_frames(Path(root), date, drive, cam) if root is not None else None
            if real is not None and not real: missing.append(f"{date}/{drive}/{cam}"); continue
            for i in range(n if real is None else min(n, len(real))):
                src = pool["raw"][pingpong(i, len(pool["raw"]))] if real is None else real[i].resolve()
                n_new += _link(src, dd / (f"{i:010d}.png" if real is None else real[i].name), symbolic); n_links += 1
    for date in sorted({d.split("/")[0] for d in plan.raw}):
        src = (Path(root) / date) if root is not None else pool["calib_dir"]
        for name in CALIB_FILES:
            if (src / name).is_file(): _copy(src / name, raw_out / date / name)
    for t in plan.test:
        date, drive, _, _, name = Path(t).parts
        dd = raw_out / date / drive / "velodyne_points" / "data"
        dd.mkdir(parents=True, exist_ok=True)
        src = pool["scan"] if root is None else Path(root, date, drive, "velodyne_points", "data", Path(name).stem + ".bin")
        if root is not None and not src.is_file(): missing.append(str(src)); continue
        n_new += _link(src.resolve() if root is not None else src, dd / (Path(name).stem + ".bin"), symbolic); n_links += 1
    odo_out = out / "odometry"
    (odo_out / "poses").mkdir(parents=True, exist_ok=True)
    for s, n in plan.odometry.items():
        d = odo_out / "sequences" / s
        if odometry_root is None:
            (d / "image_0").mkdir(parents=True, exist_ok=True)
            for i in range(n):
                n_new += _link(pool["odometry"][pingpong(i, len(pool["odometry"]))], d / "image_0" / f"{i:06d}.png", False)
                n_links += 1
            _copy(pool["odometry_calib"], d / "calib.txt")
            times = "".join(f"{0.1 * i:.6e}\n" for i in range(n))
            poses = pool["poses"][[pingpong(i, len(pool["poses"])) for i in range(n)]]
        else:
            src = Path(odometry_root) / "sequences" / s
            cam = next((c for c in ("image_2", "image_0") if (src / c).is_dir()), None)
            pose_file = Path(odometry_root) / "poses" / f"{s}.txt"
            if cam is None or not pose_file.is_file(): missing.append(str(src)); continue
            real = sorted((src / cam).glob("*.png"))[:n]
            (d / cam).mkdir(parents=True, exist_ok=True)
            for f in real: n_new += _link(f.resolve(), d / cam / f.name, True); n_links += 1
            _copy(src / "calib.txt", d / "calib.txt")
            times = "".join((src / "times.txt").read_text().splitlines(True)[:len(real)]) if (src / "times.txt").is_file() else ""
            poses = read_poses(pose_file)[:len(real)]
        if times: atomic_write_text(d / "times.txt", times)
        write_poses(odo_out / "poses" / f"{s}.txt", poses)
    du = disk_usage(out)
    counts = plan.counts()
    man = dict(what=plan.what, key=plan.key, root=str(root) if root else None,
               odometry_root=str(odometry_root) if odometry_root else None, counts=counts, links=n_links,
               new_links=n_new, missing=missing[:20], n_missing=len(missing), disk_bytes=du["bytes"],
               apparent_bytes=du["apparent"], seconds=round(time.perf_counter() - t0, 2),
               pool=None if pool is None else dict(raw=len(pool["raw"]), odometry=len(pool["odometry"]), scan=pool["scan"].name),
               complete=True)
    atomic_write_text(man_path, json.dumps(man, indent=1) + "\n")
    kind = "symbolic links into " + str(root) if root is not None else "hard links to the pool"
    say(f"{out}: {plan.what}: {n_links} {kind} ({n_new} new) in {man['seconds']:.1f} s")
    say(f"  raw: {counts['train_drives']} training drives and {counts['test_drives']} Eigen test drives of {counts['dates']} "
        f"dates, {counts['raw_frames']} frames x 2 cameras, {counts['scans']} velodyne scans of {counts['test_files']} test files")
    say(f"  odometry: sequences {', '.join(plan.odometry)} of {counts['odometry_frames']} frames in all")
    if pool is not None:
        say(f"  pool: {len(pool['raw'])} raw frames 1242x375, {len(pool['odometry'])} odometry frames 1226x370, one scan "
            f"of {pool['scan'].stat().st_size // 16} points")
    say(f"  disk: {du['bytes'] / 2**20:.1f} MB (du, each inode once) for {du['links']} names; as copies the files would "
        f"take {du_if_copied(out) / 2**30:.1f} GB")
    if missing: say(f"  not in the real tree, left out: {len(missing)}, e.g. {missing[0]}")
    return man


def du_if_copied(out: Path) -> int:
    "Bytes the tree's files would take if every link were a copy (the sum of the file sizes, links followed)."
    total = 0
    for dirpath, _, files in os.walk(out):
        for f in files:
            with contextlib.suppress(OSError): total += os.stat(os.path.join(dirpath, f)).st_size
    return total


# ------------------------------------------------------------------------------------------------------ measurement
_WRAP = ("import json, resource, subprocess, sys\n"
         "r = subprocess.run(sys.argv[2:]).returncode\n"
         "u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
         "open(sys.argv[1], 'w').write(json.dumps({'maxrss_kb': u.ru_maxrss, 'cpu_s': u.ru_utime + u.ru_stime}))\n"
         "sys.exit(r)\n")

_PREPARE = r'''
import json, os, sys, time
import epipolar_sfm.prepare as d              # the stages prepare_sequence calls, timed where it looks them up
try: T = json.loads(open(sys.argv[1]).read())  # a rerun after a kill adds its times to what the killed run timed;
except (OSError, ValueError): T = {}           # the counts are the rerun's own (it goes over every sequence again)
for s in T.values(): s.update({k: 0 for k in s if k not in ("s", "cpu", "worker_cpu")})
def dump():
    with open(sys.argv[1] + ".tmp", "w") as f: f.write(json.dumps(T))
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
def timed(name, fn, count=None):
    def w(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try: out = fn(*a, **k); return out
        finally:
            s = T.setdefault(name, {"s": 0.0, "cpu": 0.0, "worker_cpu": 0.0, "calls": 0, "units": 0})
            s["s"] += time.perf_counter() - t0; s["cpu"] += time.process_time() - c0; s["calls"] += 1
            st = getattr(locals().get("out"), "stats", None)
            if isinstance(st, dict):
                s["worker_cpu"] += float(st.get("cpu_seconds") or 0.0)
                for k in ("n_computed", "n_resumed", "units_computed", "n_units"): s[k] = s.get(k, 0) + int(st.get(k) or 0)
            if count is not None:
                try: s["units"] += count(a, locals().get("out"))
                except Exception: pass
            dump()
    return w
d.sequence_motion = timed("motion", d.sequence_motion)
d.build_cache = timed("build_cache", d.build_cache, lambda a, out: len(out.pairs))
d.footage_stats = timed("footage", d.footage_stats, lambda a, out: 1)
d.write_frame_store = timed("store", d.write_frame_store, lambda a, out: len(a[0]))
d.export_eigen_gt = timed("eigen_gt", d.export_eigen_gt)
try: rc = d.cli_prepare(sys.argv[2:])
finally: dump()
sys.exit(rc)
'''

_INDEX = r'''
import json, sys, time
t0 = time.perf_counter()
from epipolar_sfm.config import TrainConfig
from epipolar_sfm.trainer import build_datasets
t1 = time.perf_counter()
cfg = TrainConfig(data=sys.argv[1], size=(int(sys.argv[2]), int(sys.argv[3])), val_split="eigen_zhou_val")
tr, val = build_datasets(cfg)
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "work_s": t2 - t1, "units": len(tr), "val": 0 if val is None else len(val),
                  "sequences": len(tr.sequences)}))
'''

_LOADER = r'''
import json, sys, time
t0 = time.perf_counter()
from epipolar_sfm.config import TrainConfig
from epipolar_sfm.trainer import build_datasets, make_loader
cfg = TrainConfig(data=sys.argv[1], size=(int(sys.argv[2]), int(sys.argv[3])), workers=int(sys.argv[4]), batch_size=int(sys.argv[5]))
tr, _ = build_datasets(cfg, verbose=False)
sampler, loader = make_loader(tr, cfg)
sampler.set_epoch(0, 0)
it = iter(loader); next(it)                       # start-up (workers, first batch) is not counted
t1 = time.perf_counter(); n = b = 0
for _ in range(int(sys.argv[6])):
    try: x = next(it)
    except StopIteration:
        sampler.set_epoch(1, 0); it = iter(loader); x = next(it)
    b += 1; n += 0 if x is None else x["tgt"].shape[0]
t2 = time.perf_counter()
print(json.dumps({"startup_s": t1 - t0, "work_s": t2 - t1, "units": b, "snippets": n, "snippets_per_s": n / (t2 - t1)}))
'''


def _load() -> str: return " ".join(f"{x:.1f}" for x in os.getloadavg())


def _tree_rss(p) -> int:
    try:
        import psutil
        proc = psutil.Process(p.pid)
        total = 0
        for q in [proc, *proc.children(recursive=True)]:
            with contextlib.suppress(psutil.Error): total += q.memory_info().rss
        return total
    except Exception:
        return 0


def _tree_cpu(p) -> float:
    """CPU seconds (user + system) of process `p` and its descendants so far: each live process's own time and that of
    the children it has reaped (so that the workers of a pool that already ended still count, once)."""
    try:
        import psutil
        proc = psutil.Process(p.pid)
        total = 0.0
        for q in [proc, *proc.children(recursive=True)]:
            with contextlib.suppress(psutil.Error):
                t = q.cpu_times(); total += t.user + t.system + t.children_user + t.children_system
        return total
    except Exception:
        return float("nan")


def read_ledger(ledger: Path | None) -> list:
    "The runs a ledger holds (`run_stage(..., ledger=)`): [{'started', 'wall_s', 'cpu_s', 'peak_rss_mb', 'ended', 'rc'}]."
    try: d = json.loads(Path(ledger).read_text())
    except (TypeError, OSError, ValueError): return []
    return d if isinstance(d, list) else []


def run_stage(cmd: list, log: Path, env: dict | None = None, kill_after: float | None = None, kill_when=None,
              ledger: Path | None = None) -> dict:
    """Run `cmd` (a wrapper records its children's largest RSS), its output saved to `log` line by line with the seconds
    since the start; {'rc', 'wall_s', 'peak_rss_mb' (tree, polled), 'max_proc_rss_mb', 'cpu_s', 'killed', 'lines':
    [(s, text)]}. `kill_after`: SIGKILL its whole process group after that many seconds, as a power cut would;
    `kill_when`: the same as soon as `kill_when()` is true (polled every 0.2 s). `ledger`: a JSON file of the runs of
    one piece of work, this one appended and rewritten every 30 s (and at its end), so that a run killed from outside
    (a session's end, a power cut) keeps what it cost; 'ledger' in the result lists them all."""
    log.parent.mkdir(parents=True, exist_ok=True)
    rus = log.with_suffix(".rusage.json")
    with contextlib.suppress(FileNotFoundError): rus.unlink()
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", _WRAP, str(rus), *map(str, cmd)], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, bufsize=1, env=full_env, cwd=ROOT, start_new_session=True)
    lines, killed = [], False
    runs = read_ledger(ledger) if ledger else []
    mine = dict(started=time.strftime("%Y-%m-%dT%H:%M:%S"), wall_s=0.0, cpu_s=0.0, peak_rss_mb=0.0, ended=False, rc=None)
    runs.append(mine)
    def note_run(final=False):
        if ledger is None: return
        mine.update(wall_s=round(time.perf_counter() - t0, 2), cpu_s=round(cpu_polled, 2), peak_rss_mb=round(peak / 2**20, 1))
        if final: mine.update(ended=True, rc=p.returncode, cpu_s=round(cpu if math.isfinite(cpu) else cpu_polled, 2))
        atomic_write_text(ledger, json.dumps(runs, indent=1) + "\n")
    last_note = time.perf_counter()
    with open(log, "w") as f:
        f.write("$ " + " ".join(map(str, cmd)) + "\n")

        def pump():
            for line in p.stdout:
                s = time.perf_counter() - t0
                lines.append((s, line.rstrip("\n")))
                f.write(f"[{s:8.2f}] {line}"); f.flush()
        th = threading.Thread(target=pump, daemon=True); th.start()
        peak, cpu_polled = 0, 0.0
        while p.poll() is None:
            peak = max(peak, _tree_rss(p)); cpu_polled = max(cpu_polled, _tree_cpu(p)); time.sleep(0.2)
            if time.perf_counter() - last_note > 30: note_run(); last_note = time.perf_counter()
            if p.poll() is None and ((kill_after is not None and time.perf_counter() - t0 > kill_after)
                                     or (kill_when is not None and kill_when())):
                cpu_polled = max(cpu_polled, _tree_cpu(p))
                os.killpg(p.pid, signal.SIGKILL); p.wait(); killed = True
        th.join(timeout=30)
    wall = time.perf_counter() - t0
    try: ru = json.loads(rus.read_text()); maxrss, cpu = ru["maxrss_kb"] / 1024, float(ru.get("cpu_s", "nan"))
    except (OSError, ValueError, KeyError): maxrss = cpu = float("nan")
    cpu = max(cpu, cpu_polled) if math.isfinite(cpu) else cpu_polled      # rusage misses a forkserver's workers
    note_run(final=True)
    return dict(rc=p.returncode, wall_s=wall, peak_rss_mb=peak / 2**20 if peak else maxrss, max_proc_rss_mb=maxrss,
                cpu_s=cpu, killed=killed, lines=lines, ledger=runs)


def _json_line(lines) -> dict:
    for _, l in reversed(lines):
        if l.startswith("{"):
            with contextlib.suppress(ValueError): return json.loads(l)
    return {}


def prepared_paths(root: Path) -> list:
    "What `prepare` wrote under `root`: caches, motion files, resized frames, gt_depths.npz."
    out = list(root.rglob("essential_*")) + list(root.rglob("motion_*.json")) + list(root.rglob(".frames"))
    return out + ([root / "gt_depths.npz"] if (root / "gt_depths.npz").exists() else [])


def clean_prepared(root: Path):
    "Remove what `prepare` wrote under `root` (`prepared_paths`): the next one starts cold."
    for p in prepared_paths(root):
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def _begin(marker: Path, clean) -> bool:
    """Start a stage that writes a lot: `clean()` (a cold start) and leave `marker`, removed when the stage completes.
    If `marker` is already there, an earlier run was interrupted: nothing is cleaned, the stage resumes (True)."""
    if marker.is_file(): return True
    clean()
    marker.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(marker, time.strftime("%Y-%m-%dT%H:%M:%S") + "\n")
    return False


def odometry_view(src: Path, dst: Path, sequences=("09", "10")) -> Path:
    "An odometry root at `dst` holding `sequences` of `src`: real folders (prepare writes there), the frame folders linked."
    if dst.exists(): shutil.rmtree(dst)
    (dst / "poses").mkdir(parents=True)
    for s in sequences:
        a, b = src / "sequences" / s, dst / "sequences" / s
        if not a.is_dir(): raise FileNotFoundError(f"{a}: odometry sequence {s} not found")
        b.mkdir(parents=True)
        for c in a.iterdir():
            if c.is_dir(): os.symlink(c.resolve(), b / c.name)
            elif c.suffix == ".txt": shutil.copyfile(c, b / c.name)
        shutil.copyfile(src / "poses" / f"{s}.txt", dst / "poses" / f"{s}.txt")
    return dst


def tag(fraction: float) -> str: return f"{100 * fraction:g}pct"


def tree_for(out: Path, fraction: float) -> Path:
    return out if fraction >= 1 else out.with_name(f"{out.name}-{tag(fraction)}")


def _cli(*args) -> list: return [sys.executable, "-m", "epipolar_sfm.studies.cli", *map(str, args)]


def _commit() -> str:
    "The commit the stages run (short hash, '+dirty' where epipolar_sfm/ or bench/ differ from it): a row's provenance."
    if not hasattr(_commit, "v"):
        git = lambda *c: subprocess.run(["git", *c], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        h = git("rev-parse", "--short=7", "HEAD")
        _commit.v = (h + ("+dirty" if git("status", "--porcelain", "--", "epipolar_sfm", "bench") else "")) if h else ""
    return _commit.v


def _row(stage, fraction, units, unit, r, disk_bytes=0.0, work_s=None, startup_s=None, note="", load0=""):
    work = r["wall_s"] if work_s is None else work_s
    cpu = r.get("cpu_s", float("nan"))
    cpu_ok = isinstance(cpu, float) and math.isfinite(cpu) and units
    return dict(stage=stage, fraction=fraction, units=units, wall_s=round(r["wall_s"], 2),
                cpu_s=round(cpu, 2) if cpu_ok else "", cpu_per_unit_s=round(cpu / units, 5) if cpu_ok else "",
                peak_rss_mb=round(r["peak_rss_mb"], 1), disk_mb=round(disk_bytes / 2**20, 2),
                per_unit_s=round(work / units, 5) if units else float("nan"), unit=unit, work_s=round(work, 2),
                startup_s="" if startup_s is None else round(startup_s, 2), max_proc_rss_mb=round(r["max_proc_rss_mb"], 1),
                load_start=load0, load_end=_load(), commit=_commit(), note=note)


FOOTAGE_UNIT = "pair measured"


def footage_pairs(raw: Path) -> int:
    """The pairs prepare's footage measurement measured over the tree's sequences (the `footage.pairs` of their motion
    files): the work of its timed time, over every run of a prepare killed and run again (a rerun keeps the footage of
    a sequence whose cache it reads back whole, so the timer's own count is the rerun's sequences only)."""
    n = 0
    for p in raw.rglob("motion_*.json"):
        with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
            n += int((json.loads(p.read_text()).get("footage") or {}).get("pairs") or 0)
    return n


def recount_prepare(rows: list, a) -> list:
    """The prepare:footage rows counted in sequences (by the timer) counted again in `FOOTAGE_UNIT` (`footage_pairs` of
    the fraction's tree), and the disk of the prepare rows as all that prepare wrote there (`prepared_paths`: a resumed
    prepare's rerun wrote only part of it), where the tree is at hand; the times as they were."""
    out = []
    for r in rows:
        if r["stage"] == "prepare":
            raw = tree_for(Path(a.out), float(r["fraction"])) / "raw"
            paths = prepared_paths(raw) if raw.is_dir() else []
            if paths: r = dict(r, disk_mb=round(disk_usage(*paths)["bytes"] / 2**20, 2))
        if r["stage"] == "prepare:footage" and r["unit"] == "sequence":
            raw = tree_for(Path(a.out), float(r["fraction"])) / "raw"
            n = footage_pairs(raw) if raw.is_dir() else 0
            if n:
                cpu = float(r["cpu_s"]) if r.get("cpu_s") not in ("", None) else float("nan")
                r = dict(r, units=n, unit=FOOTAGE_UNIT, per_unit_s=round(float(r["work_s"] or r["wall_s"]) / n, 5),
                         cpu_per_unit_s=round(cpu / n, 5) if math.isfinite(cpu) else "")
        out.append(r)
    return out


def kill_census(raw: Path) -> dict:
    "What a killed prepare left: complete caches, and the chunk files of unfinished sequences with the pairs they hold."
    from epipolar_sfm.essential_cache import _read_chunk
    chunks = sorted(raw.rglob("essential_*.parts/chunk_*.npz"))
    units = 0
    for c in chunks:
        with contextlib.suppress(Exception): units += len(_read_chunk(c)[0])
    return dict(caches=len(list(raw.glob("*/*/essential_*.npz"))), chunks=len(chunks), chunk_units=units)


def interruption(a, fraction: float, raw: Path, logs: Path, save, full_cpu: float | None) -> None:
    """`prepare` killed (SIGKILL to its whole process group, as a power cut would) after `a.interrupt_after` seconds,
    then run again to the end. Counts the five-point chunks finished on disk at the kill and the ones the rerun read
    back (a finished chunk computed again would be a bug), and the CPU the interruption cost: both runs' CPU less the
    uninterrupted run's (`full_cpu`): the chunks that were in flight."""
    import signal as _signal
    clean_prepared(raw)
    timers = logs / "prepare_killed.timers.json"
    cmd = [sys.executable, "-c", _PREPARE, timers, raw, "--split", "eigen_zhou_train", "--eigen-gt", "--no-progress",
           "--size", *a.size, *(["--workers", a.workers] if a.workers is not None else [])]
    log = logs / "prepare_killed.log"
    with open(log, "w") as f:
        p = subprocess.Popen(list(map(str, cmd)), stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                             env={**os.environ, "PYTHONUNBUFFERED": "1"})
        t0 = time.perf_counter(); cpu1 = 0.0
        while p.poll() is None and time.perf_counter() - t0 < a.interrupt_after:
            cpu1 = max(cpu1, _tree_cpu(p)); time.sleep(1.0)
        if p.poll() is not None:
            print(f"[{tag(fraction)}] prepare finished within {a.interrupt_after:g} s: nothing to interrupt"); return
        cpu1 = max(cpu1, _tree_cpu(p))
        os.killpg(p.pid, _signal.SIGKILL); p.wait()
    killed_at = time.perf_counter() - t0
    done_caches = len(list(raw.rglob("essential_*.npz")))
    chunks = sorted(str(c) for c in raw.rglob("essential_*.parts/chunk_*.npz"))
    l0 = _load()
    r = run_stage(cmd, logs / "prepare_resumed.log")
    if r["rc"]: print(f"[{tag(fraction)}] the rerun failed: see {logs / 'prepare_resumed.log'}"); return
    T = json.loads(timers.read_text()) if timers.is_file() else {}
    b = T.get("build_cache", {})
    units, computed, n_units = b.get("units", 0), b.get("units_computed", 0), b.get("n_units", 0)
    reread = n_units - computed                                   # chunk units the rerun found finished
    lost = (cpu1 + r["cpu_s"] - full_cpu) if full_cpu else float("nan")
    note = (f"killed at {killed_at:.0f} s ({cpu1:.0f} CPU s): {done_caches} caches complete, {len(chunks)} chunks of the "
            f"interrupted sequence(s) on disk; the rerun read back {reread} finished units and computed {computed} of "
            f"{n_units}; both runs' CPU {cpu1 + r['cpu_s']:.0f} s against {full_cpu or float('nan'):.0f} s uninterrupted")
    save(_row("prepare:resume", fraction, len(chunks), "chunk on disk", r, note=note + f"; lost {lost:.0f} CPU s", load0=l0)
         | dict(cpu_per_unit_s=""))                           # not a cost per unit of work: no growth flag
    print(f"[{tag(fraction)}] {note}")


def _log_steps(run: Path) -> int:
    "The largest training step in `run/log.csv` (0: none yet)."
    try:
        with open(run / "log.csv", newline="") as f:
            return max([int(float(r["step"])) for r in csv.DictReader(f) if r.get("kind") == "train"] or [0])
    except (OSError, ValueError, KeyError): return 0


def train_resume(a, fraction: float, raw: Path, work: Path, logs: Path, thr: dict, save, say) -> None:
    """`train` on the full index killed (SIGKILL to its process group) once its first checkpoint (step N = half the
    steps) is on disk and it has logged a step beyond it, then the same command again: it resumes from the
    checkpoint. Measures the steps redone (trained after the checkpoint, lost with the kill) and the rerun's start-up
    (its wall time less its own clock's span)."""
    from epipolar_sfm.checkpoints import read_checkpoint
    rd = work / "train-resume"
    if rd.exists(): shutil.rmtree(rd)
    H, W = a.size
    n = max(a.train_steps // 2, 1)
    cmd = _cli("train", "--data", raw, "--steps", 2 * n, "--ckpt-every", n, "--size", H, W, "--net", f"width={a.width}",
               "--lr", "1e-3", "--batch", a.batch, "--workers", a.loader_workers, "--log-every", 1,
               "--no-progress", "--tensorboard", "off", "--device", a.device, "--out", rd)
    last = rd / "checkpoints" / "last.pt"
    k = run_stage(cmd, logs / "train_killed.log", env=thr, kill_when=lambda: last.is_file() and _log_steps(rd) > n)
    if not k["killed"]:
        say(f"train_resume: the run ended (exit {k['rc']}) before it could be killed after its checkpoint; see {logs / 'train_killed.log'}")
        return
    at_kill, ck = _log_steps(rd), read_checkpoint(last)
    l0 = _load(); r = run_stage(cmd, logs / "train_resumed.log", env=thr)
    if r["rc"]: say(f"train_resume: the rerun failed; see {logs / 'train_resumed.log'}"); return
    import pandas as pd
    lg = pd.read_csv(rd / "log.csv"); lg = lg[lg.kind == "train"]
    span = float(lg.elapsed_s.max()) - float(ck.get("elapsed_s", 0.0))
    redone = at_kill - int(ck["step"])
    note = (f"killed at step {at_kill} ({k['wall_s']:.0f} s), the checkpoint at step {ck['step']}; the rerun resumed "
            f"from step {int(ck['step'])} and ended at step {int(lg.step.max())}: {redone} step(s) redone; its start-up "
            f"{r['wall_s'] - span:.1f} s (wall less its own clock)")
    save(_row("train:resume", fraction, redone, "step redone", r, disk_usage(rd)["bytes"], startup_s=r["wall_s"] - span,
              note=note, load0=l0) | dict(cpu_per_unit_s="", per_unit_s=float("nan")))
    say(note)


def measure_fraction(a, fraction: float, save) -> None:
    "Every stage of `a.stages` at `fraction`; `save(row)` keeps each row as soon as it is measured."
    out = Path(a.out)
    tree = tree_for(out, fraction)
    work = Path(a.work) / f"work-{tag(fraction)}"
    logs = work / "logs"
    raw, odo = tree / "raw", tree / "odometry"
    H, W = a.size
    thr = {} if a.threads == 0 else {"OMP_NUM_THREADS": str(a.threads), "MKL_NUM_THREADS": str(a.threads)}
    run_dir = work / "train"
    say = lambda s: print(f"[{tag(fraction)}] {s}", flush=True)

    def failed(stage, r):
        say(f"{stage}: exit code {r['rc']}; see {logs / (stage + '.log')}")
        tail = [l for _, l in r["lines"][-5:]]
        for l in tail: print("    " + l)

    if "fabricate" in a.stages:
        cmd = [sys.executable, __file__, "--out", tree, "--fraction", fraction, *(["--overwrite"] if a.overwrite else [])]
        if a.root: cmd += ["--root", a.root]
        if a.odometry_root: cmd += ["--odometry-root", a.odometry_root]
        l0 = _load(); r = run_stage(cmd, logs / "fabricate.log")
        if r["rc"]: failed("fabricate", r); return
        man = json.loads((tree / MANIFEST).read_text())
        save(_row("fabricate", fraction, man["links"], "link", r, man["disk_bytes"], work_s=man["seconds"],
                  note=f"{man['links']} links ({man['new_links']} new); as copies {du_if_copied(tree) / 2**30:.2f} GB", load0=l0))
    if not (tree / MANIFEST).is_file():
        say(f"{tree}: no tree (run the fabricate stage first)"); return

    if "prepare" in a.stages:
        timers = logs / "prepare.timers.json"
        ledger = work / "prepare.ledger.json"          # every run of this prepare, killed ones too: the row sums them
        resumed = _begin(work / "prepare.incomplete",
                         lambda: (clean_prepared(raw), timers.unlink(missing_ok=True), ledger.unlink(missing_ok=True)))
        cmd = [sys.executable, "-c", _PREPARE, timers, raw, "--split", "eigen_zhou_train", "--eigen-gt", "--no-progress",
               "--size", H, W, *(["--workers", a.workers] if a.workers is not None else [])]
        l0 = _load()
        killed = (run_stage(cmd, logs / "prepare_killed.log", kill_after=a.kill_after, ledger=ledger)
                  if a.kill_after and not resumed else None)
        if killed and not killed["killed"]: r, killed = killed, None      # it finished before the kill
        elif killed:
            on_disk = kill_census(raw)
            kept = read_ledger(ledger); kept[-1]["census"] = on_disk        # what the kill left, for a later rerun too
            atomic_write_text(ledger, json.dumps(kept, indent=1) + "\n")
            say(f"prepare killed at {killed['wall_s']:.0f} s ({killed['cpu_s']:.0f} CPU s): {on_disk['caches']} caches "
                f"complete, {on_disk['chunks']} chunks ({on_disk['chunk_units']} pairs) of unfinished sequences on disk")
            r = run_stage(cmd, logs / "prepare.log", ledger=ledger)
        else:
            r = run_stage(cmd, logs / "prepare.log", ledger=ledger)
        disk = disk_usage(*prepared_paths(raw))["bytes"]     # all it wrote, by every run of a resumed prepare too
        if r["rc"]:                          # a failed or interrupted stage keeps the rows measured before
            failed("prepare", r); return
        T = json.loads(timers.read_text()) if timers.is_file() else {}
        pairs = T.get("build_cache", {}).get("units", 0)
        lines = (killed or r)["lines"]              # the estimate of the whole work: the first run's
        first = lines[0] if lines else (float("nan"), "")
        est = next(((s, l) for s, l in lines if l.startswith("estimate") or "about" in l), None)
        runs = r["ledger"]
        if len(runs) > 1:                             # killed here or by an earlier invocation: the whole work's cost
            fin = lambda v: v if isinstance(v, (int, float)) and math.isfinite(v) else 0.0
            r = dict(r, wall_s=sum(fin(x["wall_s"]) for x in runs), cpu_s=sum(fin(x["cpu_s"]) for x in runs),
                     peak_rss_mb=max(fin(x["peak_rss_mb"]) for x in runs))
        note = (f"RESUMED: the times sum the {len(runs)} runs of {ledger.name}; " if resumed else "") + \
            f"first line at {first[0]:.1f} s: {first[1][:90]!r}"
        if est: note += f"; estimate at {est[0]:.1f} s: {est[1][:160]!r}"
        cen = runs[-2].get("census") if len(runs) > 1 else None      # the last kill's census (this invocation's or an earlier one's)
        if cen:                                       # the row is the cost of the whole work: every run together
            b = T.get("build_cache", {})
            reread = b.get("n_units", 0) - b.get("units_computed", 0)     # units the rerun found finished on disk
            kn = (f"killed at {runs[-2]['wall_s']:.0f} s of its run ({runs[-2]['cpu_s']:.0f} CPU s) and run again; the times "
                  f"sum all {len(runs)} runs: {cen['caches']} caches complete and {cen['chunks']} chunks ({cen['chunk_units']} pairs) "
                  f"on disk at the kill; the rerun read back {reread} finished pairs and computed {b.get('units_computed', 0)} "
                  f"of {b.get('n_units', 0)} in unfinished sequences: {cen['chunk_units'] - reread} finished pairs "
                  f"computed again")
            save(_row("prepare:resume", fraction, on_disk["chunks"], "chunk on disk", r, note=kn, load0=l0)
                 | dict(cpu_per_unit_s=""))                           # not a cost per unit of work: no growth flag
            if killed: r = dict(r, max_proc_rss_mb=max(killed["max_proc_rss_mb"], r["max_proc_rss_mb"], key=lambda v: v if v == v else -1))
            note = kn + "; " + note
            say(kn)
        save(_row("prepare", fraction, pairs, "pair", r, disk, note=note, load0=l0))
        (work / "prepare.incomplete").unlink()
        if a.interrupt_after:
            interruption(a, fraction, raw, logs, save, r.get("cpu_s"))
        g = lambda k: T.get(k, {})
        motion_s, frames = g("motion").get("s", 0.0), g("store").get("units", 0)
        parts = [("prepare:motion", frames, "frame", motion_s), ("prepare:fivepoint", pairs, "pair", g("build_cache").get("s", 0.0) - motion_s),
                 ("prepare:footage", footage_pairs(raw), FOOTAGE_UNIT, g("footage").get("s", 0.0)),
                 ("prepare:store", frames, "frame", g("store").get("s", 0.0))]
        n_gt = json.loads((tree / MANIFEST).read_text())["counts"]["test_files"]
        parts.append(("prepare:eigen_gt", n_gt, "test image", g("eigen_gt").get("s", 0.0)))
        store_bytes = sum(disk_usage(p)["bytes"] for p in raw.rglob(".frames"))
        cpu = {"prepare:motion": g("motion").get("cpu", 0.0), "prepare:footage": g("footage").get("cpu", 0.0),
               "prepare:store": g("store").get("cpu", 0.0),
               "prepare:fivepoint": g("build_cache").get("worker_cpu", 0.0) or g("build_cache").get("cpu", 0.0) - g("motion").get("cpu", 0.0)}
        for name, n, unit, s in parts:
            extra = f"; resized frames {store_bytes / max(frames, 1) / 1024:.0f} KB each" if name == "prepare:store" else ""
            if name in cpu: extra += f"; {cpu[name]:.1f} CPU s ({cpu[name] / max(n, 1):.4f} per {unit})"
            save(_row(name, fraction, n, unit, dict(r, wall_s=s, cpu_s=float(cpu.get(name, float("nan")))),
                      disk_bytes=store_bytes if name == "prepare:store" else 0,
                      work_s=s, note=f"part of prepare ({100 * s / max(r['wall_s'], 1e-9):.0f}% of its wall time){extra}", load0=l0))

    if "index" in a.stages:
        l0 = _load(); r = run_stage([sys.executable, "-c", _INDEX, raw, H, W], logs / "index.log", env=thr)
        j = _json_line(r["lines"])
        if r["rc"] or not j: failed("index", r)
        else: save(_row("index", fraction, j["units"], "snippet", r, work_s=j["work_s"], startup_s=j["import_s"],
                        note=f"{j['sequences']} sequences, {j['val']} validation snippets", load0=l0))

    if "loader" in a.stages:
        l0 = _load()
        r = run_stage([sys.executable, "-c", _LOADER, raw, H, W, a.loader_workers, a.batch, a.loader_batches],
                      logs / "loader.log", env=thr)
        j = _json_line(r["lines"])
        if r["rc"] or not j: failed("loader", r)
        else: save(_row("loader", fraction, j["units"], "batch", r, work_s=j["work_s"], startup_s=j["startup_s"],
                        note=f"{j['snippets_per_s']:.2f} snippets/s, workers {a.loader_workers}, batch {a.batch}", load0=l0))

    if "train" in a.stages:
        if run_dir.exists(): shutil.rmtree(run_dir)
        cmd = _cli("train", "--data", raw, "--steps", a.train_steps, "--size", H, W, "--net", f"width={a.width}",
                   "--lr", "1e-3", "--batch", a.batch, "--workers", a.loader_workers, "--log-every", a.log_every,
                   "--no-progress", "--tensorboard", "off", "--device", a.device, "--out", run_dir)
        l0 = _load(); r = run_stage(cmd, logs / "train.log", env=thr)
        if r["rc"]: failed("train", r)
        else:
            import pandas as pd
            lg = pd.read_csv(run_dir / "log.csv"); lg = lg[lg.kind == "train"]
            a0, a1 = lg.iloc[0], lg.iloc[-1]
            per = (a1.elapsed_s - a0.elapsed_s) / max(a1.step - a0.step, 1)
            save(_row("train", fraction, int(a1.step - a0.step), "step", r, disk_usage(run_dir)["bytes"],
                      work_s=per * (a1.step - a0.step), startup_s=r["wall_s"] - a1.elapsed_s,
                      note=f"{1 / per:.3f} steps/s after step {int(a0.step)}; {a.batch / per:.2f} snippets/s; "
                           f"start-up = wall - the run's own clock", load0=l0))

    if "train_resume" in a.stages:
        train_resume(a, fraction, raw, work, logs, thr, save, say)

    ckpt_ok = (run_dir / "checkpoints").is_dir()
    if "eval_depth" in a.stages:
        if not ckpt_ok: say("eval_depth: no trained run (the train stage first)")
        else:
            ev = work / "eval-depth"
            if ev.exists(): shutil.rmtree(ev)
            cmd = _cli("eval-depth", run_dir, "--data", raw, "--device", a.device, "--no-progress", "--out-dir", ev, "--force")
            l0 = _load(); r = run_stage(cmd, logs / "eval_depth.log", env=thr)
            res = [json.loads(p.read_text()) for p in ev.glob("*.json")]
            if r["rc"] or not res: failed("eval_depth", r)
            else:
                n = int(res[0].get("n_images", 0))
                save(_row("eval_depth", fraction, n, "test image", r, disk_usage(ev)["bytes"],
                          note=f"{res[0].get('n_missing_gt', 0)} of 697 without ground truth (not in the tree)", load0=l0))

    view = work / "odometry-0910"
    if "prepare_odometry" in a.stages:
        resumed = _begin(work / "prepare_odometry.incomplete", lambda: odometry_view(odo, view))
        before = disk_usage(view)["bytes"]
        cmd = [sys.executable, "-c", _PREPARE, logs / "prepare_odometry.timers.json", view, "--cache-at-full-resolution",
               "--no-progress", "--size", H, W, *(["--workers", a.workers] if a.workers is not None else [])]
        l0 = _load(); r = run_stage(cmd, logs / "prepare_odometry.log")
        T = json.loads((logs / "prepare_odometry.timers.json").read_text()) if (logs / "prepare_odometry.timers.json").is_file() else {}
        if r["rc"]: failed("prepare_odometry", r); return
        save(_row("prepare_odometry", fraction, T.get("build_cache", {}).get("units", 0), "pair", r,
                  disk_usage(view)["bytes"] - before, load0=l0,
                  note=("RESUMED an interrupted run; " if resumed else "") + "odometry 09 and 10, E at full resolution"))
        (work / "prepare_odometry.incomplete").unlink()

    if "eval_pose" in a.stages:
        if not ckpt_ok or not view.is_dir(): say("eval_pose: needs the train and prepare_odometry stages first")
        else:
            ev = work / "eval-pose"
            if ev.exists(): shutil.rmtree(ev)
            cmd = _cli("eval-pose", run_dir, "--data", view, "--sequences", "09", "10", "--device", a.device,
                       "--no-progress", "--out-dir", ev, "--force")
            l0 = _load(); r = run_stage(cmd, logs / "eval_pose.log", env=thr)
            res = [json.loads(p.read_text()) for p in ev.glob("*.json")]
            if r["rc"] or not res: failed("eval_pose", r)
            else:
                n = sum(int(v.get("n_snippets", 0)) for v in res[0]["sequences"].values())
                save(_row("eval_pose", fraction, n, "snippet", r, disk_usage(ev)["bytes"],
                          note="sequences 09 and 10 (" + ", ".join(f"{k}: {v['n_frames_sequence']} frames" for k, v in res[0]["sequences"].items()) + ")",
                          load0=l0))


_CPU_NOTE = re.compile(r"; ([0-9.]+) CPU s \(([0-9.]+) per ")

def read_rows(path: Path) -> list:
    "The rows of stages.csv; a prepare part measured before the CPU columns existed takes its CPU from its note."
    if not path.is_file(): return []
    with open(path, newline="") as f: rows = list(csv.DictReader(f))
    for r in rows:
        m = _CPU_NOTE.search(r.get("note") or "")
        if not r.get("cpu_per_unit_s") and m: r["cpu_s"], r["cpu_per_unit_s"] = m.group(1), m.group(2)
    return rows


def write_rows(path: Path, rows: list):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    w.writeheader()
    order = {s: i for i, s in enumerate(STAGES)}
    key = lambda r: (float(r["fraction"]), order.get(str(r["stage"]).split(":")[0], 99), str(r["stage"]))
    for r in sorted(rows, key=key): w.writerow(r)
    atomic_write_text(path, buf.getvalue())


def _per_unit(rows: list, column: str) -> dict:
    by = {}
    for r in rows:
        with contextlib.suppress(ValueError, TypeError, KeyError):
            v = float(r[column])
            if math.isfinite(v) and v > 0: by.setdefault(r["stage"], {})[float(r["fraction"])] = v
    return by

def _split_startup(rows: list, stage: str) -> bool:
    "Whether the rows of `stage` time their start-up apart from their work (index, loader, train)."
    return any(r["stage"] == stage and r.get("startup_s") not in ("", None) for r in rows)


def growth_flags(rows: list) -> list:
    """[(stage, smallest fraction, largest, ratio of cost per unit, basis)] over the stages measured at two or more
    fractions. The basis is CPU seconds per unit where both ends have them (the processes' own CPU time, which other
    work on a shared machine does not inflate), else wall seconds per unit; a stage that times its start-up apart
    (index, loader, train) is judged on the wall seconds of its work per unit, since its CPU time holds the start-up
    (the loader's holds the index it builds first, which the index stage measures)."""
    wall, cpu = _per_unit(rows, "per_unit_s"), _per_unit(rows, "cpu_per_unit_s")
    out = []
    for s, d in wall.items():
        if len(d) < 2 or s.endswith(":resume"): continue      # the resume row is an experiment, not a cost per unit
        lo, hi = min(d), max(d)
        c = cpu.get(s, {})
        if lo in c and hi in c and not _split_startup(rows, s): out.append((s, lo, hi, c[hi] / c[lo], "cpu"))
        else: out.append((s, lo, hi, d[hi] / d[lo], "work wall" if _split_startup(rows, s) else "wall"))
    return out


def plot(rows: list, path: Path, flags: list, retime: dict | None = None):
    """cost.png: seconds per unit of work (left) and peak RSS (right) of each stage against the fraction (log x); with
    `retime` (meta.json's `footage_retime`) the footage measurement timed again in one process beside its row."""
    import matplotlib; matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    flagged = {s: g for s, _, _, g, _ in flags if g > GROWTH_FLAG}
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw=dict(width_ratios=[3, 2]))
    stages = list(dict.fromkeys(r["stage"] for r in rows))
    colours, markers = plt.get_cmap("tab20").colors, "osD^v<>ph*X"
    num = lambda v: float(v) if v not in ("", None) else float("nan")
    for k, s in enumerate(stages):
        if s.endswith(":resume"): continue
        mine = [r for r in rows if r["stage"] == s]
        ends = [min(mine, key=lambda r: num(r["fraction"])), max(mine, key=lambda r: num(r["fraction"]))]
        col = ("cpu_per_unit_s" if all(num(r.get("cpu_per_unit_s")) > 0 for r in ends) and not _split_startup(rows, s)
               else "per_unit_s")     # as the flags judge: CPU seconds where both ends have them (the shares between
        # without them are left out) and the stage does not time its start-up apart, else wall seconds (of its work)
        mine = sorted((num(r["fraction"]), num(r[col]), num(r["peak_rss_mb"])) for r in mine)
        pts = [(f, y, m) for f, y, m in mine if math.isfinite(y) and y > 0]
        if not pts: continue
        unit = ("CPU s per " if col == "cpu_per_unit_s" else "s per ") + next(r["unit"] for r in rows if r["stage"] == s)
        x = [100 * f for f, _, _ in pts]
        kw = dict(color=colours[k % 20], marker=markers[k % len(markers)], ls="--" if ":" in s else "-",
                  lw=2.5 if s in flagged else 1.2)
        ax.plot(x, [y for _, y, _ in pts], label=f"{s} ({unit})" + (f": x{flagged[s]:.2f}, GROWS" if s in flagged else ""), **kw)
        if ":" not in s: bx.plot(x, [m for _, _, m in pts], label=s, **kw)
    if retime:
        pts = sorted((float(k.replace("pct", "")), float(v)) for k, v in retime["cpu_per_pair_s"].items())
        ax.plot([x for x, _ in pts], [y for _, y in pts], color="black", marker="v", ls=":", lw=1.5,
                label=f"prepare:footage re-timed, the shares in one process (CPU s per pair): x{retime['growth']:.2f}")
    fr = sorted({100 * num(r["fraction"]) for r in rows} | {1, 5, 20, 100})
    for a_ in (ax, bx):
        a_.set_xscale("log"); a_.set_yscale("log"); a_.set_xlim(0.6, 160)
        a_.set_xticks(fr); a_.set_xticklabels([f"{f:g}%" for f in fr]); a_.minorticks_off()
        a_.set_xlabel("share of the full KITTI work (log)"); a_.grid(True, which="both", alpha=0.3)
    ax.set_ylabel("seconds per unit of work (log): CPU seconds where measured, else wall")
    ax.set_title(f"cost per unit of work (flat: the stage scales linearly; flagged above {GROWTH_FLAG}x)", fontsize=9)
    bx.set_ylabel("peak RSS of the stage's processes, MB (log)"); bx.set_title("memory", fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5)); bx.legend(fontsize=6, loc="best")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp: fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def measure(a) -> int:
    from epipolar_sfm.studies.provenance import write_meta
    results = Path(a.results)
    results.mkdir(parents=True, exist_ok=True)
    csv_path = results / "stages.csv"
    rows = read_rows(csv_path)
    t0 = time.time()

    def save(row):
        nonlocal rows
        rows = read_rows(csv_path)            # as it is now: another invocation may be measuring other stages beside this one
        rows = [r for r in rows if not (r["stage"] == row["stage"] and float(r["fraction"]) == float(row["fraction"]))] + [row]
        write_rows(csv_path, rows)
        print(f"  {row['stage']:18s} {row['units']:>7} {row['unit']:10s} wall {row['wall_s']:8.1f} s  "
              f"{row['per_unit_s']:.4g} s/{row['unit']}  peak {row['peak_rss_mb']:.0f} MB  disk {row['disk_mb']:.1f} MB", flush=True)

    if not a.replot:
        for f in a.fraction: measure_fraction(a, f, save)
    rows = recount_prepare(read_rows(csv_path), a)
    if rows: write_rows(csv_path, rows)      # in the columns and units of this version (CPU seconds of older rows from their notes)
    flags = growth_flags(rows)
    for s, lo, hi, g, basis in flags:
        print(f"{'FLAG' if g > GROWTH_FLAG else 'ok  '} {s}: {basis} cost per unit x{g:.2f} from {tag(lo)} to {tag(hi)}")
    rt = None
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        rt = json.loads((results / "meta.json").read_text()).get("footage_retime")
        if rt: print(f"{'FLAG' if rt['flagged'] else 'ok  '} prepare:footage re-timed in one process (--retime-footage, "
                     f"{rt['date'][:10]}): cpu cost per pair x{rt['growth']:.2f}")
    if rows: plot(rows, results / "cost.png", flags, rt)
    argv = " ".join(["bench/kitti_size.py", *sys.argv[1:]])
    base = dict(kind="kitti-size", fractions=sorted({float(r["fraction"]) for r in rows}),
                settings=dict(size=list(a.size), width=a.width, batch=a.batch, train_steps=a.train_steps,
                              threads=a.threads, workers=a.workers, loader_workers=a.loader_workers,
                              root=a.root, odometry_root=a.odometry_root),
                flags=[dict(stage=s, smallest=lo, largest=hi, growth=round(g, 3), basis=basis, flagged=g > GROWTH_FLAG)
                       for s, lo, hi, g, basis in flags])
    command = ("nice -n 15 python bench/kitti_size.py --measure --fraction "
               + " ".join(f"{f:g}" for f in base["fractions"]) + (f" --root {a.root}" if a.root else "")
               + (f" --odometry-root {a.odometry_root}" if a.odometry_root else ""))
    if a.replot:                             # the figure and the flags again; the invocations as they were
        try: old = json.loads((results / "meta.json").read_text())
        except (OSError, ValueError): old = {}
        atomic_write_text(results / "meta.json", json.dumps({**old, **{k: v for k, v in base.items() if k != "settings"},
                                                             "command": command}, indent=1) + "\n")
    else:
        write_meta([results], base, command, time.time() - t0, argv, SimpleNamespace(threads=a.threads, parallel=1))
    print(f"wrote {csv_path}, {results / 'cost.png'}, {results / 'meta.json'}")
    return 0


RETIME_COLUMNS = ("fraction", "sequence", "frames", "pairs", "cpu_s", "wall_s", "cpu_per_pair_s", "wall_per_pair_s",
                  "same_as_prepare")


def retime_footage(a) -> int:
    """`--retime-footage`: prepare's footage measurement (`prepare.footage_stats`, the same function on the same caches
    and pairs) timed again on the prepared tree of every fraction at hand, in one process, the fractions taken in turn
    sequence by sequence (the 1% tree's first, the 5% tree's first, ..., then the second of each), so that every
    share is timed under the same load. prepare's own prepare:footage row sums the runs of a prepare that was killed and
    run again, each under the load of its hour; this is the growth of the measurement's cost alone. Reads the trees,
    writes nothing there: a tree whose motion files another MOTION_VERSION wrote is refused (the measurement would
    measure the motion again and rewrite them), so run it with the package that prepared the trees (their rows' commit).
    Writes results/kitti-size/footage_retime.csv (a row per sequence) and the `footage_retime` entry of meta.json."""
    from epipolar_sfm.data import KittiRaw
    from epipolar_sfm.essential_cache import load_essential_cache
    from epipolar_sfm.motion_plan import MOTION_VERSION, motion_path
    from epipolar_sfm.prepare import fivepoint_size, footage_stats
    from epipolar_sfm.studies.provenance import machine_info
    results = Path(a.results)
    fractions = sorted({float(r["fraction"]) for r in read_rows(results / "stages.csv") if r["stage"] == "prepare:footage"}
                       | set(a.fraction or []))
    work, size = {}, tuple(a.size)
    for f in fractions:
        raw = tree_for(Path(a.out), f) / "raw"
        if not raw.is_dir(): print(f"  {tag(f)}: no tree at {raw.parent}, passed over"); continue
        seqs = []
        for seq in KittiRaw(raw).sequences:
            mp = motion_path(seq)
            if not mp.is_file(): continue
            d = json.loads(mp.read_text())
            if not d.get("footage"): continue                      # not measured by prepare (no targets in the split)
            if d.get("version") != MOTION_VERSION:
                raise ValueError(f"{mp}: motion version {d.get('version')}, this package reads {MOTION_VERSION}: run "
                                 "--retime-footage with the package that prepared the tree (the stages' commit)")
            cache = seq.cache_path(fivepoint_size(seq.size, "auto", size))
            if not cache.is_file(): raise ValueError(f"{cache}: the five-point cache prepare wrote is missing")
            seqs.append((seq, cache, d["footage"]))
        if seqs: work[f] = seqs
    if not work: raise ValueError(f"--retime-footage: no prepared tree at {a.out} or its -<F>pct siblings")
    load0, t0, rows = _load(), time.time(), []
    for i in range(max(map(len, work.values()))):
        for f, seqs in work.items():
            if i >= len(seqs): continue
            seq, cache, stored = seqs[i]
            c = load_essential_cache(cache)
            w0, c0 = time.perf_counter(), time.process_time()
            fs = footage_stats(seq, c, size)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            same = fs["pairs"] == stored.get("pairs") and all(abs(fs[k] - stored.get(k, -1)) < 1e-4 for k in ("followers", "moving"))
            n = max(fs["pairs"], 1)
            rows.append(dict(fraction=f, sequence=seq.name, frames=len(seq), pairs=fs["pairs"], cpu_s=round(cpu, 3),
                             wall_s=round(wall, 3), cpu_per_pair_s=round(cpu / n, 5), wall_per_pair_s=round(wall / n, 5),
                             same_as_prepare=same))
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=RETIME_COLUMNS); wr.writeheader()
    for r in sorted(rows, key=lambda r: (r["fraction"], r["sequence"])): wr.writerow(r)
    atomic_write_text(results / "footage_retime.csv", buf.getvalue())
    per = {f: sum(r["cpu_s"] for r in rows if r["fraction"] == f) / max(sum(r["pairs"] for r in rows if r["fraction"] == f), 1)
           for f in work}
    lo, hi = min(per), max(per)
    for f in work:
        n = [r for r in rows if r["fraction"] == f]
        print(f"  {tag(f):>6}: {len(n):3d} sequences, {sum(r['pairs'] for r in n):5d} pairs, {per[f]:.4f} CPU s a pair, "
              f"{sum(r['wall_s'] for r in n) / max(sum(r['pairs'] for r in n), 1):.4f} s a pair; as prepare measured: "
              f"{sum(r['same_as_prepare'] for r in n)}/{len(n)}")
    g = per[hi] / per[lo]
    print(f"{'FLAG' if g > GROWTH_FLAG else 'ok  '} prepare:footage re-timed: cpu cost per pair x{g:.2f} from {tag(lo)} to {tag(hi)}")
    m = machine_info()
    entry = dict(command="python bench/kitti_size.py --retime-footage", commit=m["commit"], cpu=m["cpu"],
                 date=time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t0)), seconds=round(time.time() - t0, 1),
                 load_start=load0, load_end=_load(), cpu_per_pair_s={tag(f): round(v, 5) for f, v in per.items()},
                 growth=round(g, 3), smallest=lo, largest=hi, flagged=g > GROWTH_FLAG,
                 sequences=len(rows), same_as_prepare=sum(r["same_as_prepare"] for r in rows))
    try: meta = json.loads((results / "meta.json").read_text())
    except (OSError, ValueError): meta = {}
    atomic_write_text(results / "meta.json", json.dumps({**meta, "footage_retime": entry}, indent=1) + "\n")
    print(f"wrote {results / 'footage_retime.csv'} and meta.json's footage_retime")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/kitti-size/tree", help="the tree (at a fraction below 1, --measure uses OUT-<F>pct)")
    p.add_argument("--fraction", type=float, nargs="+", default=None,
                   help="share(s) of the work, e.g. 0.01 0.05 0.2 1 (default: 1 to fabricate, 0.01 to measure)")
    p.add_argument("--drives", type=int, default=None, help="instead of --fraction: this many training drives (and test drives)")
    p.add_argument("--frames", type=int, default=None, help="with --drives: at most this many frames per drive and sequence")
    p.add_argument("--root", default=None, help="a real KITTI raw root: link its files instead of fabricating them")
    p.add_argument("--odometry-root", default=None, help="a real KITTI odometry root (sequences/NN/, poses/NN.txt)")
    p.add_argument("--overwrite", action="store_true", help="replace a tree of another plan at --out")
    p.add_argument("--measure", action="store_true", help="run and measure the stages (see above)")
    p.add_argument("--replot", action="store_true", help="only the figure, the flags and meta.json again, from stages.csv")
    p.add_argument("--retime-footage", action="store_true",
                   help="time prepare's footage measurement again on every prepared tree at hand, the shares in turn in "
                        "one process (see retime_footage)")
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES, help="the stages to measure (default: all)")
    p.add_argument("--results", default="results/kitti-size")
    p.add_argument("--work", default="runs/kitti-size", help="the stages' outputs and logs (work-<F>pct/)")
    p.add_argument("--size", type=int, nargs=2, default=[128, 416], metavar=("H", "W"), help="training size")
    p.add_argument("--width", type=float, default=0.25, help="channel multiplier of the networks in the train stage")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--train-steps", type=int, default=12)
    p.add_argument("--log-every", type=int, default=2)
    p.add_argument("--loader-batches", type=int, default=10)
    p.add_argument("--loader-workers", type=int, default=0, help="DataLoader processes of the loader and train stages")
    p.add_argument("--workers", type=int, default=None, help="prepare's five-point processes (default: its own, all cores)")
    p.add_argument("--threads", type=int, default=1, help="torch/BLAS threads of the train and eval stages (0: torch's default)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--kill-after", type=float, default=None, metavar="S",
                   help="the measured prepare itself killed after S seconds and run again to the end (its row sums both "
                        "runs; a prepare:resume row says what the rerun redid): the interruption at a size too large to run twice")
    p.add_argument("--interrupt-after", type=float, default=None, metavar="S",
                   help="after the prepare stage, prepare again killed after S seconds and rerun: what the resume redoes")
    a = p.parse_args(argv)
    try:
        if a.frames is not None and a.drives is None: p.error("--frames: goes with --drives N")
        if a.drives is not None and a.fraction: p.error("--drives: instead of --fraction, not with it")
        if a.root and not Path(a.root).is_dir(): p.error(f"--root: {a.root} is not a folder (expected a KITTI raw root)")
        if a.odometry_root and not Path(a.odometry_root, "sequences").is_dir():
            p.error(f"--odometry-root: expected a KITTI odometry root holding sequences/, got {a.odometry_root}")
        for name in ("batch", "train_steps", "log_every", "loader_batches"):
            if getattr(a, name) < 1: p.error(f"--{name.replace('_', '-')}: expected an integer >= 1, got {getattr(a, name)}")
        if a.retime_footage: return retime_footage(a)
        if a.replot: a.measure, a.fraction = True, a.fraction or []
        if a.measure:
            if a.drives is not None: p.error("--measure: measures fractions (--fraction), not --drives")
            a.fraction = a.fraction or [0.01]
            for f in a.fraction: make_plan(f)                      # every fraction checked before any work
            return measure(a)
        if a.fraction and len(a.fraction) > 1: p.error("--fraction: one share to fabricate (several only with --measure)")
        plan = make_plan(a.fraction[0] if a.fraction else 1.0, a.drives, a.frames)
        fabricate(a.out, plan, a.root, a.odometry_root, a.overwrite)
        return 0
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"kitti_size: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
