"""bench/own_footage.py: the footage it makes (KITTI-360 with a follower pasted in a queue, and a lorry alongside), the
recipe it reads, the train argv with a prior, and the CSV columns of eval-depth's filled and valid scores."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from epipolar_sfm.core import fixture

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import own_footage as of  # noqa: E402

K360 = [552.554261, 552.554261, 682.049453, 238.769549]


def test_the_followers_box_stands_on_the_road_at_its_depth():
    K = K360
    t, b, l, r = of.queue_box(K)
    c = of.QUEUE_CAR
    # back-project the bottom row's centre and intersect its ray with the road plane y = camera height (float64)
    ray = np.linalg.inv(np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]])) @ np.array([(l + r) / 2, b, 1.0])
    Z = c["camera_height_m"] / ray[1]
    assert abs(Z - c["depth_m"]) < 0.1, Z                          # rounding the row to a pixel: < 0.1 m at 9 m
    assert abs((b - t) * Z / K[1] - c["height_m"]) < 0.05 and abs((r - l) * Z / K[0] - c["width_m"]) < 0.05


@pytest.fixture(scope="module")
def slice_src():
    src = fixture("kitti360_slice")
    if src is None: pytest.skip("fixture kitti360_slice absent")
    return src


@pytest.fixture(scope="module")
def queue(slice_src, tmp_path_factory):
    return of.make_kitti360_queue(tmp_path_factory.mktemp("queue"))


@pytest.fixture(scope="module")
def lorry(slice_src, tmp_path_factory):
    return of.make_kitti360_lorry(tmp_path_factory.mktemp("lorry"))


def _held_out(ev):
    return Path(ev[ev.index("--data") + 1]), int(ev[ev.index("--frames") + 1].split("-")[0])


def test_the_queue_footage_keeps_the_follower_in_place(slice_src, queue):
    import cv2
    src = slice_src
    frames, K, ev = queue
    t, b, l, r = of.queue_box(K)
    imgs = sorted(frames.glob("*.png"))
    assert len(imgs) == 47 and (frames / "K.txt").is_file()
    first, last = cv2.imread(str(imgs[0])), cv2.imread(str(imgs[-1]))
    np.testing.assert_array_equal(first[t:b, l:r], last[t:b, l:r])  # the follower keeps its pixels
    assert np.abs(first.astype(int) - last.astype(int))[:t].mean() > 10   # while the street moves
    test, n = _held_out(ev)
    dep = cv2.imread(str(test / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    orig = cv2.imread(str(src / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    patch, opatch = dep[t:b, l:r], orig[t:b, l:r]
    assert (patch > 0).sum() == (opatch > 0).sum() > 100
    np.testing.assert_allclose(patch[patch > 0] / 256, of.QUEUE_CAR["depth_m"], atol=1 / 256)
    outside = np.ones(dep.shape, bool); outside[t:b, l:r] = False
    np.testing.assert_array_equal(dep[outside], orig[outside])     # the rest of the lidar untouched


def test_the_lorry_covers_about_a_third_of_the_frame_on_the_right(lorry):
    import cv2
    frames, K, _ = lorry
    size = cv2.imread(str(sorted(frames.glob("*.png"))[0])).shape[:2]
    mask = of.lorry_region(K, size)[0]
    assert 0.25 <= mask.mean() <= 0.40, mask.mean()
    cols = np.flatnonzero(mask.any(0))
    assert cols.min() > 2 * size[1] / 3 - 10 and cols.max() == size[1] - 1          # the right third, to the edge
    assert mask[-1].any() and mask[0].any()                                          # from the road (the bottom row) up
    t, b, l, r = of.queue_box(K)
    assert not mask[t:b, l:r].any()                                                  # beside the follower
    assert of.pasted_share("kitti360-lorry", K, size) == pytest.approx(mask.mean() + (b - t) * (r - l) / mask.size)
    assert of.pasted_share("kitti360-stop", K, size) == 0 and of.pasted_share("synthetic-hard", K, size) is None


def test_the_lorry_footage_differs_from_the_queue_only_on_the_lorry(queue, lorry):
    import cv2
    (qf, _, qev), (lf, K, lev) = queue, lorry
    q_imgs, l_imgs = sorted(qf.glob("*.png")), sorted(lf.glob("*.png"))
    assert [p.name for p in q_imgs] == [p.name for p in l_imgs] and len(l_imgs) == 47
    qt, lt = _held_out(qev)[0], _held_out(lev)[0]
    q_imgs += sorted((qt / "frames").glob("*.png")); l_imgs += sorted((lt / "frames").glob("*.png"))
    assert len(l_imgs) == 47 + 16
    mask = of.lorry_region(K, cv2.imread(str(l_imgs[0])).shape[:2])[0]
    lorry0 = cv2.imread(str(l_imgs[0]))
    for q, p in zip(q_imgs, l_imgs):
        a, b = cv2.imread(str(q)), cv2.imread(str(p))
        differ = (a != b).any(-1)
        assert not differ[~mask].any(), p.name                             # the rest of the frame is the queue's
        assert differ[mask].mean() > 0.9, (p.name, differ[mask].mean())
        assert not (b != lorry0).any(-1)[mask].any(), p.name                # the lorry keeps its pixels in every frame
    # textured, not a flat colour: its pixels spread, and most have a neighbour a few levels away
    gray = cv2.cvtColor(cv2.imread(str(l_imgs[0])), cv2.COLOR_BGR2GRAY).astype(int)
    gx = np.abs(np.diff(gray, axis=1))[mask[:, 1:] & mask[:, :-1]]
    assert gray[mask].std() > 25 and np.mean(gx >= 2) > 0.3, (gray[mask].std(), np.mean(gx >= 2))


def test_the_lorrys_ground_truth_is_its_planes_depth(slice_src, queue, lorry):
    import cv2
    (_, _, qev), (_, K, lev) = queue, lorry
    test, n = _held_out(lev)
    dep = cv2.imread(str(test / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    qdep = cv2.imread(str(_held_out(qev)[0] / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED)
    mask = of.lorry_region(K, dep.shape)[0]
    assert (dep[mask] > 0).sum() == (qdep[mask] > 0).sum() > 1000                # every lidar point under it, no more
    np.testing.assert_array_equal(dep[~mask], qdep[~mask])                       # the rest: the queue's ground truth
    # one lidar pixel under the lorry, against the ray-plane intersection in float64: the ray K^-1 (u, v, 1) meets the
    # plane n . X = 3.5 (n = the camera's x axis) at t = 3.5 / (n . ray); its depth is t ray_z
    vs, us = np.nonzero(mask & (dep > 0))
    v, u = int(vs[len(vs) // 2]), int(us[len(us) // 2])
    Kinv = np.linalg.inv(np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]], np.float64))
    ray = Kinv @ np.array([u, v, 1.0])
    n_, lateral = np.array([1.0, 0, 0]), 3.5
    X = lateral / (n_ @ ray) * ray
    assert 0 <= 1.55 - X[1] <= 3.8 and X[2] <= 7.5 + 1e-9                          # on the lorry's side, above the road
    assert abs(dep[v, u] / 256 - X[2]) <= 0.5 / 256 + 1e-9, (u, v, dep[v, u] / 256, X[2])
    # and every lidar pixel under it
    rays = Kinv @ np.stack([us, vs, np.ones_like(us)]).astype(np.float64)
    np.testing.assert_allclose(dep[vs, us] / 256, lateral / rays[0] * rays[2], atol=0.5 / 256 + 1e-9)


def test_the_recipe_is_read_from_the_readme():
    cmds = of.readme_recipe()
    assert "prepare" in cmds and "train" in cmds
    argv = of.recipe_commands(cmds, Path("f"), [1, 2, 3, 4], Path("r"), 10)
    tr = argv[1]
    assert tr[tr.index("--steps") + 1] == "10" and tr[tr.index("--data") + 1] == "f" and "--init" not in tr
    tr = of.recipe_commands(cmds, Path("f"), [1, 2, 3, 4], Path("r"), 10, init=Path("runs/prior"))[1]
    assert tr[tr.index("--init") + 1] == "runs/prior" and tr.count("--init") == 1
    assert [a for a in tr if a not in ("--init", "runs/prior")] == argv[1]        # the recipe otherwise as it is


def fabricated_eval(filled=0.3, unfilled=0.5, valid=0.25):
    "An eval-depth result JSON of `--valid-mask on --fill-movers on`, with the keys it has."
    m = lambda a: dict(abs_rel=a, sq_rel=2 * a, rmse=5.0, rmse_log=0.4, a1=0.6, a2=0.8, a3=0.9)
    return {"model": m(filled), "constant": m(0.55), "n_images": 15, "valid_share": 0.7,
            "subsets": {"valid": {"model": m(valid + 0.01), "constant": m(0.52)},
                        "valid_scaled": {"model": m(valid - 0.01), "constant": m(0.5)},
                        "invalid": {"model": m(0.4), "constant": m(0.6)}},
            "unfilled": {"model": m(unfilled), "subsets": {"valid": {"model": m(valid), "constant": m(0.52)},
                                                           "valid_scaled": {"model": m(valid - 0.02), "constant": m(0.5)},
                                                           "invalid": {"model": m(0.9), "constant": m(0.6)}}},
            "fill": {"frames_filled": 14, "frames_without_plane": 1, "frames_wide_cone": 2, "filled_share": 0.28}}


def test_the_columns_of_a_filled_and_masked_eval():
    c = of.eval_columns(fabricated_eval())
    assert c == dict(abs_rel_unfilled=0.5, abs_rel_filled=0.3, const_abs_rel=0.55, abs_rel_valid=0.25,
                     const_abs_rel_valid=0.52, abs_rel_valid_scaled=0.23, const_abs_rel_valid_scaled=0.5, valid_share=0.7,
                     filled_share=0.28, frames_wide_cone=2, frames_without_plane=1)
    assert set(c) == set(of.EVAL_COLUMNS)
    plain = fabricated_eval()
    for k in ("unfilled", "fill", "valid_share"): del plain[k]
    del plain["subsets"]["valid"], plain["subsets"]["valid_scaled"]
    assert of.eval_columns(plain) == dict(abs_rel_unfilled=0.3, abs_rel_filled=None, const_abs_rel=0.55,
                                          abs_rel_valid=None, const_abs_rel_valid=None, abs_rel_valid_scaled=None,
                                          const_abs_rel_valid_scaled=None, valid_share=None, filled_share=None,
                                          frames_wide_cone=None, frames_without_plane=None)


@pytest.fixture
def fake_cli(tmp_path, monkeypatch):
    """The bench with its footage and its epipolar-sfm calls faked (no training): the argv of every call in `calls`."""
    calls = []

    def footage(d):
        (d / "frames").mkdir(parents=True, exist_ok=True)
        import cv2
        cv2.imwrite(str(d / "frames" / "000000.png"), np.zeros((376, 1408, 3), np.uint8))
        return d / "frames", K360, ["--data", str(d / "test"), "--frames", "3035-3049"]

    def cli(args, log):
        calls.append(list(args))
        if args[0] == "prepare":
            (Path(args[1]) / "motion_x.json").write_text(json.dumps({"footage": {"followers": 0.03, "moving": 0.01}}))
        elif args[0] == "train":
            run = Path(args[args.index("--out") + 1]); run.mkdir(parents=True, exist_ok=True)
            (run / "config.json").write_text(json.dumps({"loss": {"reg_warmup_steps": 300}, "steps": 7}))
        elif args[0] == "eval-depth":
            out = Path(args[args.index("--out-dir") + 1]); out.mkdir(parents=True, exist_ok=True)
            (out / "depth_x.json").write_text(json.dumps(fabricated_eval()))
    monkeypatch.setattr(of, "FOOTAGE", {"kitti360-stop": footage})
    monkeypatch.setattr(of, "_cli", cli)
    monkeypatch.setattr(of, "eval_flags_missing", lambda: [])
    return calls


def test_the_csv_has_the_filled_and_valid_columns_and_prior_rows(tmp_path, fake_cli):
    import pandas as pd
    prior = tmp_path / "prior"; prior.mkdir()
    out = tmp_path / "out"
    assert of.main(["--out", str(out), "--steps", "7"]) == 0
    assert of.main(["--out", str(out), "--steps", "7", "--init", str(prior)]) == 0
    trains = [c for c in fake_cli if c[0] == "train"]
    assert len(trains) == 2 and "--init" not in trains[0]
    assert trains[1][trains[1].index("--init") + 1] == str(prior.resolve())      # --init reaches the train argv
    evals = [c for c in fake_cli if c[0] == "eval-depth"]
    for e in evals: assert e[e.index("--valid-mask") + 1] == "on" and e[e.index("--fill-movers") + 1] == "on"
    df = pd.read_csv(out / "results.csv")
    assert list(df.footage) == ["kitti360-stop", "kitti360-stop+prior"]
    row = df.iloc[1]
    assert row.abs_rel_unfilled == 0.5 and row.abs_rel_filled == 0.3 == row.depth_abs_rel
    assert (row.const_abs_rel, row.abs_rel_valid, row.const_abs_rel_valid) == (0.55, 0.25, 0.52)
    assert (row.valid_share, row.filled_share, row.pasted_share, row.steps) == (0.7, 0.28, 0.0, 7)
    assert row.init == str(prior.resolve()) and pd.isna(df.iloc[0].init)
    assert json.loads((out / "meta.json").read_text())["preset"]["init"] == str(prior)
    # a row cached without the columns is scored again, not trained again
    cached = out / "kitti360-stop" / "eval.json"
    r = json.loads(cached.read_text()); del r["abs_rel_valid"]; cached.write_text(json.dumps(r))
    n = len(fake_cli)
    assert of.main(["--out", str(out), "--footage", "kitti360-stop"]) == 0
    assert [c[0] for c in fake_cli[n:]] == ["eval-depth"]


def test_a_missing_prior_and_missing_eval_flags_are_clear_errors(tmp_path, fake_cli, monkeypatch, capsys):
    with pytest.raises(SystemExit):
        of.main(["--out", str(tmp_path / "o"), "--init", str(tmp_path / "nowhere")])
    assert "--init" in capsys.readouterr().err
    monkeypatch.setattr(of, "eval_flags_missing", lambda: ["--fill-movers"])
    assert of.main(["--out", str(tmp_path / "o")]) == 2
    assert "--fill-movers" in capsys.readouterr().err and not fake_cli           # nothing trained


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    "A 2-step run on 8 synthetic frames, where eval-depth takes the eval step's flags (checked at run time)."
    missing = of.eval_flags_missing()
    if missing: pytest.skip(f"epipolar-sfm eval-depth --help lacks {' '.join(missing)} (the eval step's flags)")
    torch = pytest.importorskip("torch")
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.prepare import build_cache
    from epipolar_sfm.synthetic import make_synthetic_dataset
    from epipolar_sfm.trainer import train
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("own-eval")
    world = root / "world"
    make_synthetic_dataset(world, n_sequences=1, n_frames=8, size=(64, 208), seed=0, progress=False)
    build_cache(KittiOdometry(world).sequences[0], size=(64, 208), workers=0, progress=False)
    cfg = TrainConfig(data=str(world), steps=2, net={"width": 0.125}, size=(64, 208), batch_size=2, workers=0,
                      out=str(root / "run"), progress=False, tensorboard="off")
    return Path(train(cfg)), world


@pytest.mark.slow
def test_the_eval_step_gives_every_column(tiny_run, tmp_path):
    run, world = tiny_run
    argv = of.eval_command(run, ["--data", str(world)], tmp_path / "eval")
    with open(tmp_path / "log.txt", "w") as log: of._cli(argv, log)
    r = json.loads(next((tmp_path / "eval").glob("*.json")).read_text())
    c = of.eval_columns(r)
    assert all(c[k] is not None for k in of.EVAL_COLUMNS), c
    assert all(np.isfinite(c[k]) and c[k] >= 0 for k in of.EVAL_COLUMNS)
    assert 0 < c["valid_share"] <= 1 and 0 <= c["filled_share"] <= 1
    assert c["abs_rel_filled"] == r["model"]["abs_rel"] and c["abs_rel_unfilled"] == r["unfilled"]["model"]["abs_rel"]
    assert set(r["fill"]) >= {"frames_filled", "frames_without_plane", "filled_share"}
