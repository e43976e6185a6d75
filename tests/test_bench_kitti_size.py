"""bench/kitti_size.py: the full-size plan names every frame of the split lists; a tiny fabricated tree is what the
readers read (`detect_layout`, `KittiRaw`, `KittiOdometry`), its frames are hard links to the pool's inodes, and its
counts are those of the split lists; the growth flag; bench/gpu.sh without a GPU."""
import json
import os
from types import SimpleNamespace
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.core import fixture
from epipolar_sfm.data import KittiOdometry, KittiRaw, detect_layout

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import kitti_size as ks  # noqa: E402

LISTS = ROOT / "epipolar_sfm" / "splits" / "kitti"


def _lines(name):
    return [l.split() for l in (LISTS / name).read_text().splitlines() if l.strip()]


def test_the_full_plan_names_every_frame_of_the_lists():
    plan = ks.make_plan(1.0)
    c = plan.counts()
    test_files = [l[0] for l in _lines("test_files_eigen.txt")]
    assert (c["train_drives"], c["test_drives"], c["test_files"], c["dates"]) == (32, 28, 697, 5)
    assert plan.test == test_files
    for folder, frame, _ in _lines("eigen_zhou_train_files.txt") + _lines("eigen_zhou_val_files.txt"):
        assert int(frame) + 1 < plan.raw[folder]                       # the frame and its next one are in the tree
    for t in test_files:
        assert int(Path(t).stem) + 1 < plan.raw["/".join(t.split("/")[:2])]
    assert plan.odometry == ks.ODOMETRY_FRAMES and sum(plan.odometry.values()) == 23201
    small, big = ks.make_plan(0.01), ks.make_plan(0.2)
    train = lambda p: sum(n for d, n in p.raw.items() if d not in {"/".join(t.split("/")[:2]) for t in p.test})
    assert abs(train(small) - 0.01 * 23006) <= ks.MIN_DRIVE_FRAMES and train(big) >= 0.2 * 23006
    assert len(small.test) == 7 and small.odometry["09"] == 16
    for bad, msg in ((lambda: ks.make_plan(0), "--fraction"), (lambda: ks.make_plan(1.5), "--fraction"),
                     (lambda: ks.make_plan(drives=0), "--drives"), (lambda: ks.make_plan(drives=1, frames=2), "--frames")):
        with pytest.raises(ValueError, match=msg): bad()
    assert [ks.pingpong(i, 3) for i in range(7)] == [0, 1, 2, 1, 0, 1, 2]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    if fixture("kitti360_slice") is None or fixture("kitti_odometry") is None or fixture("kitti_raw_calib") is None:
        pytest.skip("fixtures kitti360_slice, kitti_odometry, kitti_raw_calib absent")
    out = tmp_path_factory.mktemp("kitti") / "tree"
    plan = ks.make_plan(drives=1, frames=20)
    man = ks.fabricate(out, plan, say=lambda s: None)
    return out, plan, man


def test_the_tree_is_what_the_readers_read(tree):
    out, plan, man = tree
    raw, odo = out / "raw", out / "odometry"
    assert (detect_layout(raw), detect_layout(odo)) == ("raw", "odometry")
    (train_drive,) = [d for d in plan.raw if d not in {"/".join(t.split("/")[:2]) for t in plan.test}]
    r = KittiRaw(raw)
    by = {(s.root.parent.name + "/" + s.root.name, s.camera): s for s in r.sequences}
    assert set(by) == {(d, c) for d in plan.raw for c in ("image_02", "image_03")}
    assert all(len(s) == plan.raw[d] and s.size == (375, 1242) for (d, _), s in by.items())
    # the targets are the split's lines of this drive below frame 20, each side its camera, less the static frames
    static = {(l[0] + "/" + l[1], int(l[2])) for l in _lines("static_frames.txt")}
    want = {c: sorted({int(f) for d, f, s in _lines("eigen_zhou_train_files.txt") if d == train_drive and int(f) < 20
                       and (d.split("/")[0] + "/" + d.split("/")[1], int(f)) not in static and s == side})
            for c, side in (("image_02", "l"), ("image_03", "r"))}
    got = {r.sequences[i].camera: idx for i, idx in r.targets("eigen_zhou_train").items()}
    assert got == want and len(want["image_02"]) >= 15
    # a velodyne scan for each test file, which the raw reader projects into the image
    scans = sorted(out.glob("raw/*/*/velodyne_points/data/*.bin"))
    assert len(scans) == len(plan.test) == man["counts"]["test_files"]
    t = plan.test[0].split("/")
    seq = by[(t[0] + "/" + t[1], "image_02")]
    gt = r.velodyne_depth(seq, Path(t[-1]).stem)
    assert (gt > 0).sum() > 5000 and 3 < np.median(gt[gt > 0]) < 40
    o = KittiOdometry(odo)
    assert [Path(s.root).name for s in o.sequences] == list(ks.ODOMETRY_FRAMES)
    assert all(len(s) == min(20, ks.ODOMETRY_FRAMES[Path(s.root).name]) and s.poses.shape == (len(s), 4, 4) for s in o.sequences)


def test_frames_are_hard_links_that_move(tree):
    out, plan, man = tree
    pool = sorted((out / ".pool" / "raw").glob("*.png"))
    ino = [p.stat().st_ino for p in pool]
    frames = sorted(out.glob("raw/*/*/image_0[23]/data/*.png"))
    assert len(frames) == 2 * sum(plan.raw.values()) == man["counts"]["raw_images"]
    assert all(os.stat(f).st_ino in set(ino) and os.stat(f).st_nlink > 1 for f in frames)
    d = frames[0].parent
    for i in range(12):                                                  # frame i is pool frame pingpong(i): it moves
        assert (d / f"{i:010d}.png").stat().st_ino == ino[ks.pingpong(i, len(pool))]
        assert (d / f"{i:010d}.png").stat().st_ino != (d / f"{i + 1:010d}.png").stat().st_ino
    odo_pool = {p.stat().st_ino for p in (out / ".pool" / "odometry").glob("*.png")}
    assert all(f.stat().st_ino in odo_pool for f in out.glob("odometry/sequences/*/image_0/*.png"))
    du = ks.disk_usage(out)
    assert 0 <= du["bytes"] - man["disk_bytes"] <= 8192                    # the manifest, written after its du
    assert du["bytes"] < 80 * 2**20 < ks.du_if_copied(out)                 # links count once
    again = ks.fabricate(out, plan, say=lambda s: None)                  # up to date: nothing linked again
    assert again["key"] == man["key"]
    with pytest.raises(ValueError, match="--overwrite"):
        ks.fabricate(out, ks.make_plan(drives=1, frames=10), say=lambda s: None)


def test_growth_is_flagged():
    rows = [dict(stage="a", fraction="0.01", per_unit_s="1.0"), dict(stage="a", fraction="0.2", per_unit_s="1.5"),
            dict(stage="b", fraction="0.01", per_unit_s="2.0"), dict(stage="b", fraction="0.2", per_unit_s="2.2"),
            dict(stage="c", fraction="0.01", per_unit_s="nan")]
    flags = {s: (g, basis) for s, _, _, g, basis in ks.growth_flags(rows)}
    assert {s: g for s, (g, _) in flags.items()} == pytest.approx({"a": 1.5, "b": 1.1})
    assert flags["a"][0] > ks.GROWTH_FLAG > flags["b"][0] and {b for _, b in flags.values()} == {"wall"}


def test_growth_is_judged_on_cpu_time_where_both_ends_have_it(tmp_path):
    "A stage slowed down by other work on the machine (wall x2) but not by its own (CPU x1.05) is not flagged."
    rows = [dict(stage="p", fraction="0.01", per_unit_s="0.1", cpu_per_unit_s="0.2"),
            dict(stage="p", fraction="0.2", per_unit_s="0.2", cpu_per_unit_s="0.21"),
            dict(stage="q", fraction="0.01", per_unit_s="0.1", cpu_per_unit_s=""),
            dict(stage="q", fraction="0.2", per_unit_s="0.2", cpu_per_unit_s="0.3")]
    flags = {s: (round(g, 3), basis) for s, _, _, g, basis in ks.growth_flags(rows)}
    assert flags == {"p": (1.05, "cpu"), "q": (2.0, "wall")}
    # rows written before the CPU columns: a prepare part takes its CPU from its note
    path = tmp_path / "stages.csv"
    ks.write_rows(path, [dict(stage="prepare:store", fraction=0.01, units=10, unit="frame", per_unit_s=0.05,
                              note="part of prepare (16% of its wall time); 17.9 CPU s (0.0388 per frame)")])
    (r,) = ks.read_rows(path)
    assert (float(r["cpu_s"]), float(r["cpu_per_unit_s"])) == (17.9, 0.0388)


def test_a_stage_with_its_start_up_apart_is_judged_on_its_work():
    "The loader's CPU holds the index it builds first (x1.7 here); its batches' wall time per batch (x1.1) is the basis."
    rows = [dict(stage="loader", fraction="0.01", per_unit_s="0.13", cpu_per_unit_s="0.39", startup_s="2.1"),
            dict(stage="loader", fraction="1.0", per_unit_s="0.143", cpu_per_unit_s="0.67", startup_s="5.0")]
    ((s, lo, hi, g, basis),) = ks.growth_flags(rows)
    assert (s, lo, hi, basis) == ("loader", 0.01, 1.0, "work wall") and g == pytest.approx(1.1)


def test_the_footage_is_counted_in_pairs_over_every_run(tmp_path):
    "A resumed prepare's footage timer counts the rerun's sequences only; the row counts the pairs the tree's motion files hold."
    raw = ks.tree_for(tmp_path / "tree", 0.05) / "raw"
    for k, n in enumerate((48, 48, 30)):
        d = raw / "2011_09_26" / f"drive_{k}"; d.mkdir(parents=True)
        (d / "motion_image_02.json").write_text(json.dumps({"version": 2, "footage": {"pairs": n, "followers": 0.0}}))
    (raw / "2011_09_26" / "drive_0" / "motion_image_03.json").write_text("{not json")   # unreadable: passed over
    assert ks.footage_pairs(raw) == 126
    rows = [dict(stage="prepare:footage", fraction="0.05", units="1", unit="sequence", wall_s="12.6", work_s="12.6",
                 cpu_s="6.3", per_unit_s="12.6", cpu_per_unit_s="6.3"),
            dict(stage="prepare:footage", fraction="0.2", units="2", unit="sequence", wall_s="4", work_s="4", cpu_s="",
                 per_unit_s="2", cpu_per_unit_s="")]                          # its tree is not at hand: as it was
    a = SimpleNamespace(out=str(tmp_path / "tree"))
    new, kept = ks.recount_prepare(rows, a)
    assert (new["units"], new["unit"], new["per_unit_s"], new["cpu_per_unit_s"]) == (126, ks.FOOTAGE_UNIT, 0.1, 0.05)
    assert kept == rows[1]
    # prepare's disk: all that prepare wrote in the tree (a resumed rerun's own writes are only part of it)
    (raw / "2011_09_26" / "drive_1" / "essential_image_02_832x256.npz").write_bytes(b"x" * 2**20)
    (raw / "2011_09_26" / "drive_1" / "0000000000.png").write_bytes(b"y" * 2**20)      # the tree's own frame: not counted
    (p,) = ks.recount_prepare([dict(stage="prepare", fraction="0.05", disk_mb="0.1")], a)
    want = ks.disk_usage(*ks.prepared_paths(raw))["bytes"] / 2**20
    assert 1.0 <= want < 1.2 and p["disk_mb"] == round(want, 2)


def test_gpu_script_without_a_gpu_exits_0(tmp_path):
    env = {**os.environ, "PATH": f"{tmp_path}:/usr/bin:/bin", "CUDA_VISIBLE_DEVICES": ""}   # no nvidia-smi on PATH
    r = subprocess.run(["bash", str(ROOT / "bench" / "gpu.sh")], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0 and "no GPU" in r.stdout, (r.stdout, r.stderr)


@pytest.mark.slow                                           # a prepare of the tiny tree: 15 s on 2 cores
def test_the_footage_retimed_is_what_prepare_measured(tree, tmp_path):
    "--retime-footage: prepare's footage measurement again on the tree prepare wrote, the same pairs and shares; a tree of another motion version refused."
    from epipolar_sfm.motion_plan import MOTION_VERSION
    from epipolar_sfm.prepare import cli_prepare
    out, plan, man = tree
    work = tmp_path / "tree"
    import shutil
    shutil.copytree(out, work, symlinks=True)                 # the module's tree stays unprepared for the other tests
    assert cli_prepare([str(work / "raw"), "--size", "64", "208", "--no-progress", "--no-frame-store"]) == 0
    results = tmp_path / "results"; results.mkdir()
    a = SimpleNamespace(out=str(work), results=str(results), size=[64, 208], fraction=[1.0])
    assert ks.retime_footage(a) == 0
    rows = (results / "footage_retime.csv").read_text().splitlines()
    motions = sorted((work / "raw").rglob("motion_*.json"))
    assert len(rows) == 1 + len(motions) >= 3                # a row per measured sequence (both cameras)
    rt = json.loads((results / "meta.json").read_text())["footage_retime"]
    assert rt["same_as_prepare"] == rt["sequences"] == len(motions) and rt["growth"] == 1.0
    assert all(v > 0 for v in rt["cpu_per_pair_s"].values())
    d = json.loads(motions[0].read_text()); d["version"] = MOTION_VERSION - 1
    motions[0].write_text(json.dumps(d))
    with pytest.raises(ValueError, match=f"{motions[0]}: motion version {MOTION_VERSION - 1}"):
        ks.retime_footage(a)
    assert json.loads(motions[0].read_text())["version"] == MOTION_VERSION - 1     # refused, not measured again
