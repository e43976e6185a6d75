"Evaluation end to end: metrics against hand computations, a tiny trained checkpoint through evaluate_depth/evaluate_pose, the CLI and its JSON cache."
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.eval_depth import (METRICS, cached_eval, compute_depth_errors, eigen_mask, evaluate_depth,
                                     evaluate_depth_maps, cli_eval_depth)
from epipolar_sfm.eval_pose import (cli_eval_pose, evaluate_pose, kitti_odometry_errors, snippet_ate, snippet_rmse,
                                    translation_direction_error)


# ---------------------------------------------------------------- metrics, no network

def test_depth_errors_by_hand():
    e = compute_depth_errors([2, 4, 10], [1, 5, 10])
    assert e["abs_rel"] == pytest.approx(0.25) and e["sq_rel"] == pytest.approx(0.25)
    assert e["rmse"] == pytest.approx(np.sqrt(2 / 3))
    assert e["rmse_log"] == pytest.approx(np.sqrt((np.log(2) ** 2 + np.log(1.25) ** 2) / 3))
    assert (e["a1"], e["a2"], e["a3"]) == pytest.approx((1 / 3, 2 / 3, 2 / 3))


def test_median_scaling_and_garg_crop_on_a_fabricated_gt_file(tmp_path):
    H, W = 375, 1242
    g = np.zeros((H, W), np.float32)
    g[152, 600] = g[153, 600] = 10; g[370, 600] = g[371, 600] = 20      # crop rows [153, 371)
    g[200, 43] = g[200, 44] = 30; g[200, 1196] = g[200, 1197] = 40     # crop cols [44, 1197)
    g[250, 300], g[250, 301], g[250, 302] = 60, 79.9, 80.0             # 80 is outside (gt < 80)
    np.savez_compressed(tmp_path / "gt_depths.npz", files=np.array(["a", "b"]), **{"0000": g, "0001": g})
    z = np.load(tmp_path / "gt_depths.npz")
    assert int(eigen_mask(z["0000"]).sum()) == 6 and int(eigen_mask(z["0000"], max_depth=50).sum()) == 4
    rng = np.random.default_rng(0)
    pred = rng.uniform(1, 90, (H // 3, W // 3)).astype(np.float32)
    r1 = evaluate_depth_maps([z["0000"], z["0001"]], [pred, pred])
    r2 = evaluate_depth_maps([z["0000"], z["0001"]], [pred * 0.01, pred * 0.01])
    for k in METRICS: assert r1["model"][k] == pytest.approx(r2["model"][k], rel=1e-6)
    assert [r["n_pixels"] for r in r1["per_image"]] == [6, 6]


def test_snippet_ate_by_hand_and_invariances():
    g = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2.0]]); p = np.array([[0, 0, 0], [1, 0, 1], [0, 0, 2.0]])
    assert snippet_ate(g, p) == pytest.approx(np.sqrt(5 / 6) / 3)
    assert snippet_rmse(g, p) == pytest.approx(np.sqrt(5 / 18))
    assert snippet_ate(g + 5, 9 * p - 2) == pytest.approx(np.sqrt(5 / 6) / 3)
    assert snippet_ate(g, 0.3 * g) == pytest.approx(0.0, abs=1e-12)
    t = np.array([0.3, -0.1, 1.0])
    assert translation_direction_error(t, 4 * t) == pytest.approx(0.0, abs=1e-7)
    assert translation_direction_error(t, -4 * t) == pytest.approx(np.pi)


def test_drift_of_a_straight_line_with_one_percent_scale_error():
    N = 1001
    gt = np.tile(np.eye(4), (N, 1, 1)); gt[:, 2, 3] = np.arange(N)
    pred = gt.copy(); pred[:, 2, 3] *= 1.01
    e = kitti_odometry_errors(gt, pred)
    assert 1.0 < e["t_err"] < 1.01 and e["r_err"] == pytest.approx(0.0, abs=1e-9)
    assert kitti_odometry_errors(gt, pred, align="scale")["t_err"] == pytest.approx(0.0, abs=1e-6)


def test_bad_arguments_name_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        cli_eval_depth([str(tmp_path / "run"), "--data", str(tmp_path / "nowhere")])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        cli_eval_pose([str(tmp_path / "run"), "--data", str(tmp_path / "nowhere")])
    with pytest.raises(ValueError, match="crop"):
        eigen_mask(np.ones((4, 4)), crop="kitti")


# ---------------------------------------------------------------- a tiny trained checkpoint

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    torch = pytest.importorskip("torch")
    train_mod = pytest.importorskip("epipolar_sfm.train")
    from epipolar_sfm.data import KittiOdometry, build_cache
    from epipolar_sfm.synthetic import make_synthetic_dataset
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("eval")
    world = root / "world"
    make_synthetic_dataset(world, n_sequences=1, n_frames=8, size=(64, 208), seed=0, progress=False)
    build_cache(KittiOdometry(world).sequences[0], size=(64, 208), workers=0, progress=False)
    cfg = train_mod.TrainConfig(data=str(world), steps=2, net={"width": 0.125}, size=(64, 208), batch_size=2,
                                workers=0, out=str(root / "runs" / "tiny"), progress=False, tensorboard="off")
    run = train_mod.train(cfg)
    return Path(run), world


def test_evaluate_depth_and_pose_of_a_checkpoint(tiny_run):
    run, world = tiny_run
    r = evaluate_depth(run, world, cache=False)
    assert r["n_images"] == 8 and not r["cached"] and "path" not in r
    for who in ("model", "constant"):
        assert all(np.isfinite(r[who][k]) for k in METRICS)
    for key in ("moving", "static", "low_texture", "textured"):
        assert r["subsets"][key]["model"]["n_pixels"] > 0
    assert set(r["caps"]) == {"80", "50"}
    p = evaluate_pose(run, world, sequences=["00"], cache=False)
    s = p["sequences"]["00"]
    assert s["n_snippets"] == 6 and np.isfinite(s["ate"]["mean"]) and np.isfinite(s["atde"]["mean"])
    assert s["five_point"] is not None and s["five_point"]["atde"]["n"] == 6   # the 208x64 cache next to the sequence
    assert s["five_point"]["atde"]["mean"] < 0.2


def test_cli_writes_json_and_reads_it_back(tiny_run, monkeypatch, capsys):
    import epipolar_sfm.eval_depth as ed
    import epipolar_sfm.eval_pose as ep
    from epipolar_sfm.train import load_checkpoint
    run, world = tiny_run
    sha = load_checkpoint(run).sha
    assert cli_eval_depth([str(run), "--data", str(world), "--no-progress"]) == 0
    out1 = capsys.readouterr().out
    files = sorted((run / "eval").glob("depth_*.json"))
    assert len(files) == 1 and "wrote" in out1 and "Abs Rel" in out1
    saved = json.loads(files[0].read_text())
    assert saved["checkpoint"]["sha"] == sha and saved["settings"]["max_depth"] == 80.0

    def boom(*a, **k): raise AssertionError("recomputed although a cached result exists")
    monkeypatch.setattr(ed, "predict_depth_batch", boom)
    r = evaluate_depth(run, world)
    assert r["cached"] is True and r["model"] == saved["model"]
    assert cli_eval_depth([str(run), "--data", str(world), "--no-progress"]) == 0
    assert "[cached]" in capsys.readouterr().out
    with pytest.raises(AssertionError, match="recomputed"):                 # other settings: a new key, so it computes
        evaluate_depth(run, world, max_depth=50, extra_caps=())

    assert cli_eval_pose([str(run), "--data", str(world), "--sequences", "00", "--no-progress"]) == 0
    out = capsys.readouterr().out
    pose_files = sorted((run / "eval").glob("pose_*.json"))
    assert len(pose_files) == 1 and "ATDE" in out
    traj = json.loads(pose_files[0].read_text())["sequences"]["00"]["trajectories"]
    assert Path(traj["pred"]["kitti"]).is_file() and Path(traj["gt"]["tum"]).is_file()
    monkeypatch.setattr(ep, "predict_snippets", boom)
    assert evaluate_pose(run, world, sequences=["00"])["cached"] is True


def test_the_command_line_entry_point(tiny_run):
    run, world = tiny_run
    r = subprocess.run(["epipolar-sfm", "eval-depth", str(run), "--data", str(world), "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Abs Rel" in r.stdout and "constant depth" in r.stdout
