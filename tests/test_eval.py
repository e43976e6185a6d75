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
    pytest.importorskip("epipolar_sfm.trainer")
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.trainer import train
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.prepare import build_cache
    from epipolar_sfm.synthetic import make_synthetic_dataset
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("eval")
    world = root / "world"
    make_synthetic_dataset(world, n_sequences=1, n_frames=8, size=(64, 208), seed=0, progress=False)
    build_cache(KittiOdometry(world).sequences[0], size=(64, 208), workers=0, progress=False)
    cfg = TrainConfig(data=str(world), steps=2, net={"width": 0.125}, size=(64, 208), batch_size=2,
                                workers=0, out=str(root / "runs" / "tiny"), progress=False, tensorboard="off")
    run = train(cfg)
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
    # the network on the five-point pairs: every pair has one here, so it is the network's ATDE over all pairs
    assert s["five_point"]["n_pairs_failed"] == 0
    assert abs(s["five_point"]["model_atde"]["mean"] - s["atde"]["mean"]) < 1e-12


def test_cli_writes_json_and_reads_it_back(tiny_run, monkeypatch, capsys):
    import epipolar_sfm.eval_depth as ed
    import epipolar_sfm.eval_pose as ep
    from epipolar_sfm.inference import load_checkpoint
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


# ---------------------------------------------------------------- own frames with depth/: against a float64 reimplementation

GARG = (0.40810811, 0.99189189, 0.03594771, 0.96405229)      # rows y0, y1, columns x0, x1, as fractions of the gt map
MEASURES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def reference_predictions(model, frames, select) -> dict:
    """{i: depth (h, w) float64 at the net's size} of the frames `select` of a sequence, independent of
    epipolar_sfm.eval_depth: frames read with cv2 here and given to train.predict_depth at the net's size (uint8 RGB
    resized with INTER_AREA, as evaluate_depth feeds the net; so predict_depth itself resizes nothing); a 2-view net
    gets the previous frame, the next one for the first frame."""
    import cv2
    from epipolar_sfm.inference import predict_depth
    H, W = model.size
    assert model.n_views == 2

    def net_input(k):
        bgr = cv2.imread(str(frames[k]), cv2.IMREAD_COLOR)
        return cv2.resize(np.ascontiguousarray(bgr[..., ::-1]), (W, H), interpolation=cv2.INTER_AREA)

    out = {}
    for i in select:
        d = predict_depth(model, net_input(i), net_input(i - 1 if i > 0 else i + 1)).astype(np.float64)
        assert d.shape == (H, W)
        out[i] = d
    return out


def reference_eval(preds, depths, scale, select, crop=None, min_depth=1e-3, max_depth=80.0, median_scaling=True):
    """The protocol for own frames in float64 numpy: gt read with cv2 (PNG / scale, or .npy metres), the predicted
    depth resized to the gt's size with cv2 INTER_LINEAR (depth, not disparity: depth_metrics.resize_depth), pixels with
    gt in (min_depth, max_depth) inside the crop, median scaled, clipped to the caps; the measures per image, averaged.
    Returns (mean model measures, mean constant-depth measures, per-image rows, number of frames without gt)."""
    import cv2

    def measures(g, p):
        t = np.maximum(g / p, p / g)
        return dict(abs_rel=np.mean(np.abs(g - p) / g), sq_rel=np.mean((g - p) ** 2 / g), rmse=np.sqrt(np.mean((g - p) ** 2)),
                    rmse_log=np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
                    a1=np.mean(t < 1.25), a2=np.mean(t < 1.25 ** 2), a3=np.mean(t < 1.25 ** 3), n_pixels=g.size)

    rows, const, missing = [], [], 0
    for i in select:
        if depths[i] is None:
            missing += 1
            continue
        p = Path(depths[i])
        if p.suffix == ".npy": gt = np.load(p).astype(np.float64)
        else:
            q = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            assert q.dtype == np.uint16
            gt = q.astype(np.float64) / scale
        gt[~np.isfinite(gt)] = 0
        d = cv2.resize(preds[i], (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_LINEAR)
        m = (gt > min_depth) & (gt < max_depth)
        if crop == "garg":
            y0, y1, x0, x1 = GARG
            c = np.zeros_like(m)
            c[int(y0 * gt.shape[0]):int(y1 * gt.shape[0]), int(x0 * gt.shape[1]):int(x1 * gt.shape[1])] = True
            m &= c
        g, pr = gt[m], d[m]
        ratio = np.median(g) / np.median(pr) if median_scaling else 1.0
        rows.append(measures(g, np.clip(pr * ratio, min_depth, max_depth)))
        const.append(measures(g, np.clip(np.full_like(g, np.median(g)), min_depth, max_depth)))
    mean = lambda rs: {k: float(np.mean([r[k] for r in rs])) for k in MEASURES}
    return mean(rows), mean(const), rows, missing


# evaluate_depth predicts the frames in batches and resizes in float32; the reference predicts one frame at a time and
# resizes in float64. The depths agree to float32 rounding: a few 1e-7 relative (another convolution blocking per batch
# size, another SIMD width per CPU). A continuous measure moves by at most (1 + m) / m times that (Abs Rel m ~ 0.5 for
# an untrained net: 3x): RTOL = 1e-5 leaves a margin of 10. A threshold measure (delta < 1.25^k) counts pixels: one
# whose ratio lies within that rounding of the threshold may fall on either side and moves its image's share by
# 1 / n_pixels (expected well under one such pixel per image); FLIPS of them are allowed per image, and a mean over
# images moves by at most FLIPS / (its smallest n_pixels).
CONTINUOUS, THRESHOLD = ("abs_rel", "sq_rel", "rmse", "rmse_log"), ("a1", "a2", "a3")
RTOL, FLIPS = 1e-5, 2


def check_against(r, ref, cap=None) -> float:
    """Every measure (model, constant, per image) of evaluate_depth's result `r` against the reference `ref`: the
    continuous ones within RTOL, the threshold ones within FLIPS pixels. Returns the largest relative difference."""
    model, const, rows, missing = ref
    res = r if cap is None else r["caps"][cap]
    assert res["n_images"] == len(rows)
    if cap is None: assert r["n_missing_gt"] == missing
    n_min = min(row["n_pixels"] for row in rows)
    groups = [("model", res["model"], model, n_min), ("constant", res["constant"], const, n_min)]
    if cap is None:
        assert [a["n_pixels"] for a in r["per_image"]] == [b["n_pixels"] for b in rows]
        groups += [(f"image {i}", a, b, b["n_pixels"]) for i, (a, b) in enumerate(zip(r["per_image"], rows, strict=True))]
    worst = 0.0
    for what, a, b, n in groups:
        for k in CONTINUOUS:
            rel = abs(a[k] - b[k]) / max(abs(b[k]), 1e-12)
            assert rel < RTOL, (what, k, a[k], b[k])
            worst = max(worst, rel)
        for k in THRESHOLD:
            assert abs(a[k] - b[k]) <= FLIPS / n + 1e-12, (what, k, a[k], b[k], n)
            worst = max(worst, abs(a[k] - b[k]) / max(abs(b[k]), 1e-12))
    return worst


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    "An untrained 2-view checkpoint (width 0.125, 64x208), made without training."
    torch = pytest.importorskip("torch")
    from epipolar_sfm.nets import Nets
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.inference import load_checkpoint
    from epipolar_sfm.checkpoints import save_checkpoint
    torch.manual_seed(0)
    cfg = TrainConfig(data="unused", net={"width": 0.125}, size=(64, 208))
    dn, pn = cfg.variant_spec().net.build()
    path = save_checkpoint(tmp_path_factory.mktemp("tiny") / "last.pt", Nets(dn, pn), cfg, step=0)
    model = load_checkpoint(path)
    assert model.n_views == 2
    return path, model


def _textured(rng, h, w, n, step):
    import cv2
    base = cv2.GaussianBlur(rng.random((h, w + step * n, 3)).astype(np.float32), (0, 0), 2)
    base = ((base - base.min()) / np.ptp(base) * 255).astype(np.uint8)
    return [np.ascontiguousarray(base[:, step * k:step * k + w]) for k in range(n)]


@pytest.fixture(scope="module")
def own_folder(tmp_path_factory):
    "frames/000000..7.png (96x320) with depth/ in the KITTI format: sparse lidar-like; frame 5 lacks it, frame 6 is .npy."
    import cv2
    from epipolar_sfm.kitti import write_depth_png
    root = tmp_path_factory.mktemp("own") / "drive"
    (root / "frames").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(5)
    for k, im in enumerate(_textured(rng, 96, 320, 8, 5)):
        cv2.imwrite(str(root / "frames" / f"{k:06d}.png"), im[..., ::-1])
        d = np.zeros((96, 320), np.float32)
        lidar = rng.random((96, 320)) < 0.12
        lidar[:35] = False
        d[lidar] = (2 + 45 * np.linspace(0, 1, 96)[:, None] ** 2 + 2 * k + rng.normal(0, 1, (96, 320)))[lidar]
        if k == 5: continue
        if k == 6: np.save(root / "depth" / f"{k:06d}.npy", np.where(d > 0, d, np.nan).astype(np.float32))
        else: write_depth_png(root / "depth" / f"{k:06d}.png", d)
    return root


@pytest.fixture(scope="module")
def tum_folder(tmp_path_factory):
    "A TUM RGB-D style recording: rgb/ and depth/ by timestamps (depth 4 ms later; none for frame 3), rgb.txt, depth.txt, x5000."
    import cv2
    root = tmp_path_factory.mktemp("tum") / "rgbd_dataset_fake"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rng = np.random.default_rng(6)
    t0, rgb, dep = 1305031102.175304, ["# timestamp filename"], ["# timestamp filename"]
    for k, im in enumerate(_textured(rng, 120, 160, 6, 3)):
        t = t0 + 0.0333 * k
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), im[..., ::-1])
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        if k == 3: continue
        d = 0.6 + 4 * np.linspace(0, 1, 160)[None, :] + 0.8 * np.linspace(0, 1, 120)[:, None] + 0.1 * k
        d[rng.random(d.shape) < 0.1] = 0
        cv2.imwrite(str(root / "depth" / f"{t + 0.004:.6f}.png"), np.round(d * 5000).astype(np.uint16))
        dep.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    return root


def test_kitti360_held_out_frames_match_a_float64_reimplementation(tiny_ckpt):
    from epipolar_sfm.core import fixture
    from epipolar_sfm.data import FrameFolder
    root = fixture("kitti360_slice")
    if root is None: pytest.skip("no shared/fixtures/kitti360_slice")
    _, model = tiny_ckpt
    seq = FrameFolder(root).sequences[0]
    held_out = [seq.frame_ids.index(f"{n:010d}") for n in range(3035, 3050)]
    r = evaluate_depth(model, root, frames="3035-3049", cache=False)
    assert r["settings"]["layout"] == "folder" and r["settings"]["crop"] is None and r["settings"]["depth_scale"] == [256.0]
    assert [row["name"] for row in r["per_image"]] == [f"kitti360_slice/frames/{n:010d}" for n in range(3035, 3050)]
    assert all(20000 < row["n_pixels"] < 40000 for row in r["per_image"])      # sparse lidar: ~25k of 530k pixels
    assert set(r["caps"]) == {"80", "50"}
    preds = reference_predictions(model, seq.frames, held_out)
    d = [check_against(r, reference_eval(preds, seq.depth, 256.0, held_out))]
    d.append(check_against(r, reference_eval(preds, seq.depth, 256.0, held_out, max_depth=50.0), cap="50"))
    rg = evaluate_depth(model, root, frames=[f"{n:010d}" for n in range(3035, 3050)], crop="garg", median_scaling=False,
                        extra_caps=(), cache=False)
    d.append(check_against(rg, reference_eval(preds, seq.depth, 256.0, held_out, crop="garg", median_scaling=False)))
    print(f"kitti360 3035-3049: max relative difference {max(d):.2e}")


def test_fabricated_kitti_format_folder_matches_a_float64_reimplementation(tiny_ckpt, own_folder):
    from epipolar_sfm.data import FrameFolder
    _, model = tiny_ckpt
    seq = FrameFolder(own_folder, K=(100, 100, 160, 48)).sequences[0]
    assert [p is None for p in seq.depth] == [False] * 5 + [True] + [False] * 2
    r = evaluate_depth(model, own_folder, cache=False, batch_size=3)
    assert (r["n_images"], r["n_missing_gt"], r["n_empty"]) == (7, 1, 0)
    preds = reference_predictions(model, seq.frames, range(8))
    d = [check_against(r, reference_eval(preds, seq.depth, 256.0, range(8)))]
    r2 = evaluate_depth(model, own_folder, frames="0-1,4-7", crop="garg", min_depth=1.0, max_depth=40.0, extra_caps=(),
                        cache=False)
    assert (r2["n_images"], r2["n_missing_gt"]) == (5, 1)
    assert min(row["n_pixels"] for row in r2["per_image"]) > 300
    d.append(check_against(r2, reference_eval(preds, seq.depth, 256.0, [0, 1, 4, 5, 6, 7], crop="garg",
                                               min_depth=1.0, max_depth=40.0)))
    print(f"fabricated KITTI-format folder: max relative difference {max(d):.2e}")


def test_tum_rgbd_folder_matches_a_float64_reimplementation(tiny_ckpt, tum_folder):
    from epipolar_sfm.data import FrameFolder
    _, model = tiny_ckpt
    seq = FrameFolder(tum_folder, K=(500, 500, 80, 60)).sequences[0]
    assert seq.depth_scale == 5000.0 and [p is None for p in seq.depth] == [False] * 3 + [True] + [False] * 2
    r = evaluate_depth(model, tum_folder, max_depth=10.0, extra_caps=(), cache=False)
    assert (r["n_images"], r["n_missing_gt"], r["settings"]["depth_scale"]) == (5, 1, [5000.0])
    d = [check_against(r, reference_eval(reference_predictions(model, seq.frames, range(6)), seq.depth, 5000.0, range(6),
                                         max_depth=10.0))]
    print(f"TUM RGB-D folder: max relative difference {max(d):.2e}")
    # a wrong scale changes the metric depths; median scaling makes the relative measures immune, the caps do not
    r1000 = evaluate_depth(model, tum_folder, max_depth=10.0, extra_caps=(), depth_scale=1000, cache=False)
    assert r1000["settings"]["depth_scale"] == [1000.0] and r1000["model"]["rmse"] != r["model"]["rmse"]


def test_the_cli_on_a_frame_folder(tiny_ckpt, own_folder, tmp_path, capsys):
    ckpt, model = tiny_ckpt
    out = tmp_path / "eval"
    assert cli_eval_depth([str(ckpt), "--data", str(own_folder), "--frames", "2-4", "7", "--crop", "garg",
                           "--max-depth", "60", "--also-cap", "30", "--out-dir", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "(frames 2-4 7): 4 images; crop garg, 0.001-60 m, median scaled" in printed and "Abs Rel" in printed
    saved = json.loads(next(out.glob("depth_*.json")).read_text())
    assert saved["settings"]["frames"]["n"] == 4 and saved["settings"]["caps"] == [60.0, 30.0]
    r = evaluate_depth(model, own_folder, frames=["2-4", "7"], crop="garg", max_depth=60, extra_caps=(30,), cache=False)
    for k in METRICS:
        assert saved["model"][k] == r["model"][k] and saved["caps"]["30"]["constant"][k] == r["caps"]["30"]["constant"][k]


def test_frame_folder_errors_say_what_is_expected(tiny_ckpt, own_folder, tmp_path, capsys):
    import cv2
    ckpt, model = tiny_ckpt
    plain = tmp_path / "some_folder"
    plain.mkdir()
    for k in range(3): cv2.imwrite(str(plain / f"{k:04d}.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match=r"some_folder: no depth/ ground truth beside the frames \(expected depth/<frame name>\.png"):
        evaluate_depth(model, plain)
    from epipolar_sfm.studies.cli import main
    assert main(["eval-depth", str(ckpt), "--data", str(plain), "--no-progress"]) == 1   # was: "some_folder is a folder folder"
    err = capsys.readouterr().err
    assert err.strip() == (f"epipolar-sfm eval-depth: {plain}: no depth/ ground truth beside the frames "
                           "(expected depth/<frame name>.png in KITTI depth-PNG format, or .npy metres)"), err
    (plain / "depth").mkdir()
    np.save(plain / "depth" / "other.npy", np.ones((8, 8), np.float32))
    with pytest.raises(ValueError, match="depth: no depth file named like the frames"):
        evaluate_depth(model, plain)
    with pytest.raises(ValueError, match="no frame named '12'"):
        evaluate_depth(model, own_folder, frames="1-3,12")
    with pytest.raises(ValueError, match="none of the 1 selected frames has a depth file"):
        evaluate_depth(model, own_folder, frames="5", cache=False)
    with pytest.raises(ValueError, match="pass frames="):
        evaluate_depth(model, own_folder, files=["2011_09_26/x/image_02/data/0000000000.png"])
    with pytest.raises(ValueError, match="crop"):
        evaluate_depth(model, own_folder, crop="kitti")
    sfm = tmp_path / "sfm"
    sfm.mkdir()
    (sfm / "train.txt").write_text("")
    with pytest.raises(ValueError, match="SfMLearner-prepared folder"):
        evaluate_depth(model, sfm)


# ---------------------------------------------------------------- one scaling, one key

def test_scale_depth_is_the_scaling_of_every_caller():
    "scale_depth: the protocol's scale_and_clip, the uncapped per-image median scaling (NumPy and PyTorch), the error map."
    import torch
    from epipolar_sfm.depth_metrics import scale_and_clip, scale_depth
    rng = np.random.default_rng(2)
    g = np.where(rng.random((20, 30)) < 0.5, rng.uniform(0.5, 120, (20, 30)), 0.0)
    p = rng.uniform(0.2, 3, (20, 30))
    ok = (g > 1e-3) & (g < 80)
    sp, ratio = scale_and_clip(g[ok], p[ok])
    s = scale_depth(g, p)
    assert s.ratio == pytest.approx(ratio, rel=1e-15) and np.allclose(s.pred_valid, sp, rtol=1e-15)
    assert np.array_equal(s.valid, ok) and s.pred.max() <= 80.0
    m = g > 1e-3
    u = scale_depth(g, p, max_depth=None, clip=False, min_pixels=10)
    assert np.allclose(u.pred_valid, p[m] * np.median(g[m]) / np.median(p[m]), rtol=1e-12)
    assert u.errors()["abs_rel"] == pytest.approx(np.nanmean(u.error_map()), rel=1e-12)
    gt_t, p_t = torch.from_numpy(g), torch.from_numpy(p)
    t = scale_depth(gt_t, p_t, max_depth=None, clip=False)
    mt = gt_t > 1e-3
    assert torch.allclose(t.pred_valid, p_t[mt] * gt_t[mt].median() / p_t[mt].median(), rtol=1e-12)
    assert scale_depth(g, p, min_pixels=int(ok.sum()) + 1) is None
    with pytest.raises(ValueError, match="scaling: expected 'median', 'none' or a factor"):
        scale_depth(g, p, scaling="metric")


def test_the_cache_key_is_the_settings_key(tiny_ckpt, own_folder, tmp_path):
    from epipolar_sfm.eval_cache import eval_key
    from epipolar_sfm.eval_depth import DepthEvalSettings, DepthSource
    _, model = tiny_ckpt
    r = evaluate_depth(model, own_folder, frames="0-3", extra_caps=(), out_dir=tmp_path)
    st = DepthEvalSettings(own_folder, frames="0-3", extra_caps=()).check()
    settings = st.key_settings(model, DepthSource.open(st))
    assert r["key"] == eval_key(model.sha, settings) and r["settings"]["frames"] == settings["frames"]
    r2 = evaluate_depth(model, own_folder, frames="0-3", extra_caps=(), out_dir=tmp_path, batch_size=1, keep_per_image=False)
    assert r2["cached"] and r2["key"] == r["key"]                    # what changes no number is not in the key
    with pytest.raises(ValueError, match="batch_size: expected an integer >= 1"):
        evaluate_depth(model, own_folder, batch_size=0)
