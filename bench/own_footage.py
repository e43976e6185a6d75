"""The README's own-frames recipe, as written there, on footage it was not tuned on, at the CPU budget.

The first `sh` block of README.md's "Your own frames" section is read and run: its `prepare` and `train` commands with
the footage's folder and intrinsics in place of `my_frames` and `--K`, and the budget of a 2-core laptop in place of
the recipe's size and steps (`--size 64 208 --steps STEPS`, plus `--net width=0.25 --lr 1e-3 --workers 0`). Every
other flag is the README's. The trained run is then scored with `eval-depth --valid-mask on --fill-movers on` on
held-out frames against their ground truth, beside the constant depth (median scaled, the same protocol). With
`--init RUN` the training starts from the networks of RUN (`train --init`: a run trained on other footage, e.g. the
KITTI-360 slice's `final warm-up` of `epipolar-sfm ablation --preset kitti360-cpu`), the rest of the recipe as it is;
those rows are named `<footage>+prior`.

    python bench/own_footage.py --out runs/own-footage --results results/own-footage          # every footage
    python bench/own_footage.py --out runs/own-footage --results results/own-footage \
        --init runs/kitti360-metric/runs/final_warm-up-s0                                    # every footage, from a prior
    python bench/own_footage.py --footage kitti360-stop --steps 1500 --out runs/own-footage    # one of them

Footage:
  kitti360-stop   35 real KITTI-360 frames of a town street (`shared/fixtures/kitti360_slice`, 3000-3034) with a stop
                  of 12 frames at 3017 (the frame repeated, a queue at a light); scored on 3035-3049 against the lidar
  kitti360-queue  the same real frames, stop and held-out frames with a car pasted at the same pixels of every frame
                  (a follower in the queue ahead: 1.8 x 1.4 m at 9 m on the road, its pixels cut from frame 3000's
                  parked car); its depth in the held-out frames' ground truth is the plane's 9 m where the lidar had a
                  point. `follower_depth` is the median of the predicted depth over the pasted car (median scaled
                  like the rest) over its true 9 m: a run that puts the follower at infinity reads far above 1
  kitti360-lorry  kitti360-queue's frames (follower included) with a lorry alongside pasted at the same pixels of
                  every frame (a tanker in the next lane that drives with the camera, `LORRY`): its side is the
                  vertical plane X = 3.5 m of the camera (parallel to the direction of travel, the optical axis), from
                  the road (1.55 m below the camera, the slice's height, as the queue's) up to 3.8 m, from 7.5 m ahead
                  (the cab's front) back past the frame's edge; at a pixel (u, v) the ray meets it at z = 3.5 fx /
                  (u - cx), so it covers about a third of the frame on the right. Its pixels are a texture on that
                  plane (`lorry_texture`: a steel tank with ribs, seams, a lettered band and grime, a cab with a window,
                  a skirt and wheels). In the held-out frames' ground truth, where the lidar had a point under it, the
                  plane's z. `lorry_depth`: as `follower_depth`, over the lorry's pixels, each over its plane's z
  synthetic-hard  the synthetic world with a stop and two cars that drive with the camera (120 frames, world 0);
                  scored on the held-out world (seed 1000, 40 frames) against its dense depth
  synthetic-plain the synthetic world without either (same sizes): nothing should be switched on

Writes `results.csv` and `meta.json` (date, commit, CPU, minutes) to --out and --results; one row per footage: what
`prepare` measured (`followers`, `moving`), `pasted_share` (the share of a frame's pixels that pasted vehicles cover:
the follower's box and the lorry's; 0 on kitti360-stop, empty on the synthetic worlds), `init`, the loss `train` chose,
steps, minutes, and the scores of `eval-depth`:
  depth_<measure>      the measures of the prediction with the movers filled (`--fill-movers on`: each region whose
                       depth cannot be learned gets the road's depth where it stands)
  abs_rel_filled       Abs Rel over all pixels, filled (= depth_abs_rel)
  abs_rel_unfilled     Abs Rel over all pixels, as predicted
  const_abs_rel        the constant depth's Abs Rel over all pixels
  abs_rel_valid        Abs Rel over the valid pixels (`--valid-mask on`: those whose depth the loss can learn), as
                       predicted (the fill leaves them as they are); const_abs_rel_valid: the constant's there. Both
                       with each image's median scale, which the invalid pixels' guess helps to set
  abs_rel_valid_scaled the same, with the prediction and the constant median-scaled on the valid pixels alone
                       (eval-depth's `valid_scaled`); const_abs_rel_valid_scaled
  valid_share          the share of the scored ground truth's pixels that are valid (eval-depth's)
  filled_share         the share of a frame's pixels that the fill changed, over the frames (eval-depth's)
  frames_wide_cone     the frames whose road plane the fill found only in its wider cone (`ground_fill.FILL_CONE_DEG`);
                       frames_without_plane: those it found none in, which keep their depth as predicted
`follower_depth` and `lorry_depth` are of the prediction as predicted. The eval step needs `eval-depth`'s
`--valid-mask` and `--fill-movers`: without them the bench stops, training nothing.
Runs one footage at a time with 1 torch thread; a finished footage (its eval JSON with those columns) is not trained
again (one without them is scored again).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from epipolar_sfm.studies.provenance import write_meta        # noqa: E402
from epipolar_sfm.core import atomic_path, fixture    # noqa: E402

BUDGET = ["--net", "width=0.25", "--lr", "1e-3", "--workers", "0", "--no-progress"]


def readme_recipe(readme: Path = ROOT / "README.md") -> dict:
    "{'prepare': argv, 'train': argv} of the first sh block of the README's 'Your own frames' section (comments dropped)."
    text = readme.read_text()
    m = re.search(r"^## Your own frames\n(.*?)(?=^## )", text, re.S | re.M)
    if not m: raise ValueError(f"{readme}: no '## Your own frames' section")
    block = re.search(r"```sh\n(.*?)```", m.group(1), re.S)
    if not block: raise ValueError(f"{readme}: no sh block in 'Your own frames'")
    cmds = {}
    for line in block.group(1).splitlines():
        a = shlex.split(line, comments=True)
        if len(a) >= 2 and a[0] == "epipolar-sfm" and a[1] not in cmds: cmds[a[1]] = a[2:]
    for k in ("prepare", "train"):
        if k not in cmds: raise ValueError(f"{readme}: the own-frames recipe has no `epipolar-sfm {k}` line")
    return cmds


def _replace_opt(argv: list, name: str, values: list) -> list:
    "argv with option `name`'s values replaced by `values` (appended when absent)."
    out, i = [], 0
    while i < len(argv):
        if argv[i] == name:
            i += 1
            while i < len(argv) and not argv[i].startswith("--"): i += 1
            continue
        out.append(argv[i]); i += 1
    return out + [name, *values]


def recipe_commands(recipe: dict, frames: Path, K, run: Path, steps: int, init: Path | None = None) -> list:
    """The prepare and train argv of the recipe for `frames` (intrinsics `K` = fx fy cx cy), at the CPU budget; with
    `init` (a run folder or checkpoint) the training starts from its networks (`train --init`)."""
    prep = [str(frames)] + [a for a in recipe["prepare"][1:]]            # the recipe's DATA is its first argument
    prep = _replace_opt(prep, "--K", [f"{x:.6g}" for x in K])
    prep = _replace_opt(prep, "--size", ["64", "208"]) + ["--no-progress"]
    tr = _replace_opt(list(recipe["train"]), "--data", [str(frames)])
    tr = _replace_opt(tr, "--out", [str(run)])
    tr = _replace_opt(tr, "--size", ["64", "208"])
    tr = _replace_opt(tr, "--steps", [str(steps)]) + BUDGET
    if init is not None: tr = _replace_opt(tr, "--init", [str(init)])
    return [["prepare", *prep], ["train", *tr]]


def _cli(args: list, log) -> None:
    cmd = [sys.executable, "-m", "epipolar_sfm.studies.cli", *args]
    print("$ epipolar-sfm " + shlex.join(args), file=log, flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    if r.returncode != 0: raise RuntimeError(f"epipolar-sfm {args[0]} failed (exit {r.returncode}); see {log.name}")


STOP_ORDER = list(range(18)) + [17] * 12 + list(range(18, 35))   # of frames 3000-3034: 3017 stands for 13 frames


def make_kitti360_stop(d: Path) -> tuple:
    "The KITTI-360 footage with a stop: (frames folder, K, eval-depth args)."
    src = fixture("kitti360_slice")
    if src is None: raise FileNotFoundError("shared/fixtures/kitti360_slice: not found (the kitti360-stop footage needs it)")
    frames = d / "frames"
    if not (frames / "K.txt").is_file():
        frames.mkdir(parents=True, exist_ok=True)
        train = [f for f in sorted((src / "frames").glob("*.png")) if 3000 <= int(f.stem) <= 3034]
        for i, j in enumerate(STOP_ORDER): shutil.copy(train[j], frames / f"{i:06d}.png")
        shutil.copy(src / "K.txt", frames / "K.txt")
    K = [float(x) for x in (src / "K.txt").read_text().split()[:4]]
    return frames, K, ["--data", str(src), "--frames", "3035-3049"]


QUEUE_CAR = dict(width_m=1.8, height_m=1.4, depth_m=9.0, camera_height_m=1.55, crop=(185, 270, 1095, 1230))


def queue_box(K) -> tuple:
    "(top, bottom, left, right) pixels of the pasted follower in a full-size KITTI-360 frame with intrinsics K (fx fy cx cy)."
    fx, fy, cx, cy = K
    c = QUEUE_CAR
    bottom = cy + fy * c["camera_height_m"] / c["depth_m"]                 # where the road plane is 9 m away
    h, w = fy * c["height_m"] / c["depth_m"], fx * c["width_m"] / c["depth_m"]
    return int(round(bottom - h)), int(round(bottom)), int(round(cx - w / 2)), int(round(cx + w / 2))


def _paste_follower(img, car, box):
    import cv2
    t, b, l, r = box
    out = img.copy()
    out[t:b, l:r] = cv2.resize(car, (r - l, b - t), interpolation=cv2.INTER_AREA)
    return out


def _kitti360_slice(name: str) -> tuple:
    "(the slice's folder, its K = fx fy cx cy); a clear error naming the footage `name` where the fixture is absent."
    src = fixture("kitti360_slice")
    if src is None: raise FileNotFoundError(f"shared/fixtures/kitti360_slice: not found (the {name} footage needs it)")
    return src, [float(x) for x in (src / "K.txt").read_text().split()[:4]]


def _pasted_footage(d: Path, src: Path, paste, truth) -> tuple:
    """(frames, test) folders of the slice with `paste(img)` (BGR -> BGR) in every frame: the training frames 3000-3034
    with the stop of kitti360-stop, the held-out frames 3034-3049 with their lidar changed by `truth(depth)`
    (uint16 KITTI depth PNG -> the same)."""
    import cv2
    frames, test = d / "frames", d / "test"
    if not (frames / "K.txt").is_file():
        frames.mkdir(parents=True, exist_ok=True)
        train = [f for f in sorted((src / "frames").glob("*.png")) if 3000 <= int(f.stem) <= 3034]
        for i, j in enumerate(STOP_ORDER):                                   # the same stop as kitti360-stop
            cv2.imwrite(str(frames / f"{i:06d}.png"), paste(cv2.imread(str(train[j]))))
        shutil.copy(src / "K.txt", frames / "K.txt")
    if not (test / "K.txt").is_file():
        (test / "frames").mkdir(parents=True, exist_ok=True); (test / "depth").mkdir(parents=True, exist_ok=True)
        for f in sorted((src / "frames").glob("*.png")):
            if not 3034 <= int(f.stem) <= 3049: continue                      # 3034: the first held-out frame's source
            cv2.imwrite(str(test / "frames" / f.name), paste(cv2.imread(str(f))))
            cv2.imwrite(str(test / "depth" / f.name), truth(cv2.imread(str(src / "depth" / f.name), cv2.IMREAD_UNCHANGED)))
        shutil.copy(src / "K.txt", test / "K.txt")
    return frames, test


def _follower(src: Path, K) -> tuple:
    "(paste, truth) of the follower of kitti360-queue: its pixels cut from frame 3000's parked car, its depth 9 m."
    import cv2
    box = queue_box(K)
    y0, y1, x0, x1 = QUEUE_CAR["crop"]
    car = cv2.imread(str(src / "frames" / "0000003000.png"))[y0:y1, x0:x1]

    def truth(dep):
        t, b, l, r = box
        patch = dep[t:b, l:r]
        patch[patch > 0] = int(round(QUEUE_CAR["depth_m"] * 256))            # the car hides what the lidar saw there
        return dep
    return (lambda img: _paste_follower(img, car, box)), truth


def make_kitti360_queue(d: Path) -> tuple:
    "KITTI-360 with a stop and a follower pasted in every frame: (frames folder, K, eval-depth args on the pasted held-out frames)."
    src, K = _kitti360_slice("kitti360-queue")
    frames, test = _pasted_footage(d, src, *_follower(src, K))
    return frames, K, ["--data", str(test), "--frames", "3035-3049"]


LORRY = dict(lateral_m=3.5, height_m=3.8, front_m=7.5, cab_m=2.2, camera_height_m=QUEUE_CAR["camera_height_m"], ppm=200)


def lorry_region(K, size) -> tuple:
    """(mask, z, up) of the pasted lorry in an image of `size` (H, W) with intrinsics K (fx fy cx cy), each (H, W): its
    side is the plane X = lateral_m of the camera (vertical, parallel to the optical axis, the direction of travel);
    the ray of pixel (u, v) meets it at z = lateral_m fx / (u - cx), up = camera_height_m - (v - cy) z / fy above the
    road. `mask`: where 0 <= up <= height_m and z <= front_m (the cab's front; the lorry reaches back past the frame's
    edge); `z`, `up` (metres, float64) NaN outside."""
    import numpy as np
    fx, fy, cx, cy = (float(k) for k in K)
    c = LORRY
    v, u = np.mgrid[0:int(size[0]), 0:int(size[1])].astype(np.float64)
    right = u > cx
    z = np.where(right, c["lateral_m"] * fx / np.where(right, u - cx, 1.0), np.inf)
    with np.errstate(invalid="ignore"): up = c["camera_height_m"] - (v - cy) * z / fy
    mask = right & (z <= c["front_m"]) & (up >= 0) & (up <= c["height_m"])
    return mask, np.where(mask, z, np.nan), np.where(mask, up, np.nan)


def lorry_texture(s0: float):
    """BGR uint8 texture of the lorry's side, `ppm` texels a metre: rows from height_m down to the road, columns from
    `s0` to front_m metres ahead. A tanker trailer (steel with ribs, seams, a band with lettering, grime), a gap, a
    cab (paint, window, door) at the front; a dark skirt between the wheels (tyres, rims, bolts) down to the road."""
    import cv2
    import numpy as np
    c, ppm = LORRY, LORRY["ppm"]
    ht, wt = int(round(c["height_m"] * ppm)), int(round((c["front_m"] - s0) * ppm))
    S, Y = np.meshgrid(s0 + (np.arange(wt) + 0.5) / ppm, c["height_m"] - (np.arange(ht) + 0.5) / ppm)
    rng = np.random.default_rng(0)

    def noise(sigma_m, amp):
        n = cv2.GaussianBlur(rng.standard_normal((ht, wt)).astype(np.float32), (0, 0), sigma_m * ppm)
        return (amp * n / n.std())[..., None]
    px = lambda s, y: (int(round((s - s0) * ppm)), int(round((c["height_m"] - y) * ppm)))   # texel of (s, up)
    cab0 = c["front_m"] - c["cab_m"]
    img = np.empty((ht, wt, 3), np.float32)
    img[:] = (176, 181, 186)                                                       # the tank's steel
    img += 16 * np.cos(2 * np.pi * S / 0.45)[..., None]                            # its ribs
    img += 28 * (np.sin(np.pi * np.clip((Y - 1.15) / 2.5, 0, 1)) - 0.7)[..., None]  # the cylinder's shading
    for y in (1.75, 2.95): img[np.abs(Y - y) < 0.012] *= 0.55                       # weld seams
    band = (Y > 2.15) & (Y < 2.55)
    img[band] = (40, 110, 215)                                                     # an orange band
    img[(Y < 1.15) | (Y > 3.62)] = (48, 50, 54)                                    # chassis, skirt, top rail
    img[(S > cab0 - 0.25) & (S <= cab0)] = (22, 22, 24)                            # the gap behind the cab
    cab = S > cab0
    img[cab] = (150, 72, 28)                                                       # the cab's paint
    window = cab & (Y > 2.2) & (Y < 3.25) & (S > cab0 + 0.55) & (S < c["front_m"] - 0.15)
    img[window] = (70, 58, 52)
    img[window] += 45 * np.clip(2 * (Y - 2.7) - (S - cab0 - 1.2), -1, 1)[window][:, None]   # the sky in it
    img += noise(0.01, 7) + noise(0.06, 9)                                         # grime
    out = np.clip(img, 0, 255).astype(np.uint8)
    for k, s in enumerate(np.arange(s0 + 0.35, cab0 - 0.5, 0.34)):                 # lettering on the band
        x, y = px(s, 2.5)
        w, h = int(0.2 * ppm), int(0.3 * ppm)
        cv2.rectangle(out, (x, y), (x + w // 4, y + h), (250, 250, 250), -1)
        cv2.rectangle(out, (x, y + (k % 3) * h // 2 - 4), (x + w, y + (k % 3) * h // 2 + 4), (250, 250, 250), -1)
    cv2.line(out, px(cab0 + 0.5, 1.0), px(cab0 + 0.5, 3.3), (60, 30, 10), 3)      # the door's seam
    cv2.rectangle(out, px(cab0 + 1.2, 1.55), px(cab0 + 1.45, 1.6), (200, 200, 200), -1)   # its handle
    for s in (3.2, 4.45, c["front_m"] - 0.75):                                      # wheels: tyre, rim, hub, bolts
        x, y = px(s, 0.5)
        cv2.circle(out, (x, y), int(0.5 * ppm), (18, 18, 18), -1)
        cv2.circle(out, (x, y), int(0.3 * ppm), (150, 152, 155), -1)
        cv2.circle(out, (x, y), int(0.27 * ppm), (95, 97, 100), 3)
        cv2.circle(out, (x, y), int(0.09 * ppm), (60, 60, 60), -1)
        for a in np.arange(0, 2 * np.pi, np.pi / 4):
            cv2.circle(out, (x + int(0.17 * ppm * np.cos(a)), y + int(0.17 * ppm * np.sin(a))), 4, (40, 40, 40), -1)
    out[Y < 0.04] //= 2                                                             # its shadow on the road
    return out


def render_lorry(K, size) -> tuple:
    "(BGR uint8 image (H, W, 3) of the lorry, mask (H, W)) at the pixels `lorry_region(K, size)` gives: its texture on its plane."
    import cv2
    import numpy as np
    mask, z, up = lorry_region(K, size)
    if not mask.any(): raise ValueError(f"K {list(K)}, size {tuple(size)}: the lorry's plane is outside the image")
    s0 = float(np.nanmin(z)) - 0.05
    tex, ppm = lorry_texture(s0), LORRY["ppm"]
    mx = np.nan_to_num((z - s0) * ppm - 0.5).astype(np.float32)
    my = np.nan_to_num((LORRY["height_m"] - up) * ppm - 0.5).astype(np.float32)
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.where(mask[..., None], img, 0).astype(np.uint8), mask


def make_kitti360_lorry(d: Path) -> tuple:
    """KITTI-360 with the stop and follower of kitti360-queue and a lorry alongside in every frame (`render_lorry`): (frames
    folder, K, eval-depth args on the pasted held-out frames, whose lidar under the lorry is its plane's z)."""
    import cv2
    import numpy as np
    src, K = _kitti360_slice("kitti360-lorry")
    size = cv2.imread(str(src / "frames" / "0000003000.png")).shape[:2]
    lorry, mask = render_lorry(K, size)
    _, z, _ = lorry_region(K, size)
    plane = np.round(np.nan_to_num(z) * 256).astype(np.uint16)
    paste_car, truth_car = _follower(src, K)

    def truth(dep):
        dep = truth_car(dep)
        hit = mask & (dep > 0)
        dep[hit] = plane[hit]                                                      # the lorry hides what the lidar saw there
        return dep
    frames, test = _pasted_footage(d, src, lambda img: np.where(mask[..., None], lorry, paste_car(img)), truth)
    return frames, K, ["--data", str(test), "--frames", "3035-3049"]


def pasted_depths(run: Path, test: Path, K, lorry: bool = False) -> dict:
    """{'follower_depth', and with `lorry` 'lorry_depth'}: the median over the held-out frames of the predicted depth (as
    predicted, not filled) over the pasted vehicle, median scaled by the frame's ground truth (as eval-depth scales
    it), over its true depth (the follower: the median over its box over 9 m; the lorry: the median over its pixels of
    each one's over its plane's): 1 is right; far above 1, the vehicle went to infinity."""
    import cv2
    import numpy as np
    from epipolar_sfm.depth_metrics import scale_and_clip
    from epipolar_sfm.kitti import read_image
    from epipolar_sfm.inference import load_checkpoint, predict_depth
    m = load_checkpoint(run)
    t, b, l, r = queue_box(K)
    out = {"follower_depth": [], **({"lorry_depth": []} if lorry else {})}
    for n in range(3035, 3050):
        img, prev = read_image(test / "frames" / f"{n:010d}.png"), read_image(test / "frames" / f"{n - 1:010d}.png")
        pred = predict_depth(m, img, prev)
        gt = cv2.imread(str(test / "depth" / f"{n:010d}.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 256
        ok = (gt > 1e-3) & (gt < 80)
        _, ratio = scale_and_clip(gt[ok], pred[ok])                            # eval-depth's median scaling
        out["follower_depth"].append(np.median(pred[t:b, l:r]) * ratio / QUEUE_CAR["depth_m"])
        if lorry:
            mask, z, _ = lorry_region(K, pred.shape)
            out["lorry_depth"].append(np.median(pred[mask] * ratio / z[mask]))
    return {k: float(np.median(v)) for k, v in out.items()}


def follower_depth(run: Path, test: Path, K) -> float:
    "`pasted_depths`' follower_depth: the pasted follower's median scaled predicted depth over its true 9 m."
    return pasted_depths(run, test, K)["follower_depth"]


def make_synthetic(d: Path, hard: bool) -> tuple:
    "A synthetic world as a folder of frames: (frames folder, K, eval-depth args on the held-out world)."
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.synthetic import make_synthetic_dataset
    kw = dict(speed_profile="stop", follow=True) if hard else {}
    make_synthetic_dataset(d / "world", n_sequences=1, n_frames=120, size=(64, 208), seed=0, progress=False, **kw)
    make_synthetic_dataset(d / "test", n_sequences=1, n_frames=40, size=(64, 208), seed=1000, progress=False, **kw)
    seq = KittiOdometry(d / "world").sequences[0]
    frames = d / "frames"
    if not frames.is_dir():
        frames.mkdir(parents=True)
        for f in seq.frames: shutil.copy(f, frames / Path(f).name)
    K = [seq.K[0, 0], seq.K[1, 1], seq.K[0, 2], seq.K[1, 2]]
    return frames, K, ["--data", str(d / "test")]


FOOTAGE = {"kitti360-stop": make_kitti360_stop,
           "kitti360-queue": make_kitti360_queue,
           "kitti360-lorry": make_kitti360_lorry,
           "synthetic-hard": lambda d: make_synthetic(d, True),
           "synthetic-plain": lambda d: make_synthetic(d, False)}

EVAL_FLAGS = ["--valid-mask", "on", "--fill-movers", "on"]
EVAL_COLUMNS = ["abs_rel_unfilled", "abs_rel_filled", "const_abs_rel", "abs_rel_valid", "const_abs_rel_valid",
                "abs_rel_valid_scaled", "const_abs_rel_valid_scaled", "valid_share", "filled_share", "frames_wide_cone",
                "frames_without_plane"]


def eval_flags_missing() -> list:
    "The flags of `EVAL_FLAGS` that `epipolar-sfm eval-depth --help` does not list (empty: it takes them all)."
    r = subprocess.run([sys.executable, "-m", "epipolar_sfm.studies.cli", "eval-depth", "--help"], capture_output=True,
                       text=True, cwd=ROOT)
    return [f for f in EVAL_FLAGS[::2] if f not in r.stdout]


def eval_command(run: Path, eval_args: list, out_dir: Path) -> list:
    "The eval-depth argv of a run: the footage's data and frames, the valid pixels' scores, the movers filled."
    return ["eval-depth", str(run), *eval_args, *EVAL_FLAGS, "--out-dir", str(out_dir), "--no-progress", "--force"]


def eval_columns(r: dict) -> dict:
    """The CSV's columns of an eval-depth result JSON `r` (of `eval_command`): Abs Rel over all pixels as predicted
    (`unfilled`) and filled (the top level's), the constant's, over the valid pixels (as predicted: the fill leaves
    them; the constant's), the same on the valid pixels' own scale, the valid and the filled shares, the frames filled
    on a plane of the fill's wider cone and those without a plane. A column whose part
    `r` lacks is None."""
    sub, unf, fill = r.get("subsets") or {}, r.get("unfilled"), r.get("fill")
    valid = ((unf or {}).get("subsets") or {}).get("valid") or sub.get("valid")
    scaled = ((unf or {}).get("subsets") or {}).get("valid_scaled") or sub.get("valid_scaled")
    return dict(abs_rel_unfilled=(unf or r)["model"]["abs_rel"],
                abs_rel_filled=r["model"]["abs_rel"] if unf is not None else None,
                const_abs_rel=r["constant"]["abs_rel"],
                abs_rel_valid=valid["model"]["abs_rel"] if valid else None,
                const_abs_rel_valid=sub["valid"]["constant"]["abs_rel"] if "valid" in sub else None,
                abs_rel_valid_scaled=scaled["model"]["abs_rel"] if scaled else None,
                const_abs_rel_valid_scaled=sub["valid_scaled"]["constant"]["abs_rel"] if "valid_scaled" in sub else None,
                valid_share=r.get("valid_share"),
                filled_share=(fill or {}).get("filled_share"),
                frames_wide_cone=(fill or {}).get("frames_wide_cone"), frames_without_plane=(fill or {}).get("frames_without_plane"))


def footage_label(name: str, init=None) -> str:
    "The footage's name in the CSV: `name`, with `+prior` where the training starts from the weights `init`."
    return name + ("+prior" if init is not None else "")


def pasted_share(name: str, K, size) -> float | None:
    "The share of a frame's pixels that pasted vehicles cover (0 on kitti360-stop, None on the synthetic worlds)."
    import numpy as np
    if name.startswith("synthetic"): return None
    m = np.zeros(tuple(size), bool)
    if name in ("kitti360-queue", "kitti360-lorry"):
        t, b, l, r = queue_box(K); m[t:b, l:r] = True
    if name == "kitti360-lorry": m |= lorry_region(K, size)[0]
    return float(m.mean())


def _shown(p: Path | None) -> str | None:
    "`p` relative to the repository where it lies in it (None: None)."
    if p is None: return None
    p = Path(p).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def _train(frames, K, run, steps, recipe, init, log) -> float:
    "Minutes of the recipe's prepare and train."
    t0 = time.time()
    for args in recipe_commands(recipe, frames, K, run, steps, init): _cli(args, log)
    return round((time.time() - t0) / 60, 2)


def run_footage(name: str, out: Path, steps: int, recipe: dict, init: Path | None = None) -> dict:
    """Make footage `name` in OUT/name, run the recipe (from the weights `init` when given) and eval-depth in
    OUT/<footage_label>; its row, cached in OUT/<footage_label>/eval.json (a cached row without `EVAL_COLUMNS` is scored
    again, not trained again)."""
    import cv2
    label = footage_label(name, init)
    d = out / label
    d.mkdir(parents=True, exist_ok=True)
    frames, K, eval_args = FOOTAGE[name](out / name)
    run, res_json = d / "run", d / "eval.json"
    cached = json.loads(res_json.read_text()) if res_json.is_file() else None
    if cached is not None and all(c in cached for c in EVAL_COLUMNS): return cached
    with open(d / "log.txt", "a") as log:
        minutes = cached["minutes"] if cached else _train(frames, K, run, steps, recipe, init, log)
        _cli(eval_command(run, eval_args, d / "eval"), log)
    ev = sorted((d / "eval").glob("*.json"), key=lambda p: p.stat().st_mtime)[-1]
    r = json.loads(ev.read_text())
    motion = json.loads(next(frames.glob("motion_*.json")).read_text())
    cfg = json.loads((run / "config.json").read_text())
    fo = motion.get("footage") or {}
    first = next(iter(sorted(frames.glob("*.png"))))
    row = dict(footage=label, frames=len(list(frames.glob("*.png"))), followers=fo.get("followers"), moving=fo.get("moving"),
               pasted_share=pasted_share(name, K, cv2.imread(str(first)).shape[:2]), init=_shown(init),
               loss=json.dumps(cfg["loss"], sort_keys=True), steps=cfg["steps"], minutes=minutes,
               **{f"depth_{k}": v for k, v in r["model"].items()}, **eval_columns(r), n_images=r["n_images"])
    if name in ("kitti360-queue", "kitti360-lorry"):
        row.update({k: round(v, 3) for k, v in pasted_depths(run, Path(eval_args[eval_args.index("--data") + 1]), K, name == "kitti360-lorry").items()})
    with atomic_path(res_json, suffix=".json") as tmp: Path(tmp).write_text(json.dumps(row, indent=1) + "\n")
    return row


def _write_results(df, folders) -> None:
    "results.csv into every folder: these rows, and the rows of other footage already there."
    import pandas as pd
    for f in folders:
        f.mkdir(parents=True, exist_ok=True)
        old = f / "results.csv"
        d = df
        if old.is_file():
            prev = pd.read_csv(old)
            d = pd.concat([prev[~prev.footage.isin(df.footage)], df], ignore_index=True)
        with atomic_path(old, suffix=".csv") as tmp: d.to_csv(tmp, index=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--footage", nargs="+", default=list(FOOTAGE), choices=list(FOOTAGE))
    ap.add_argument("--steps", type=int, default=1500, help="training steps (the CPU budget: 1500 at 208x64, width 0.25)")
    ap.add_argument("--init", default=None, metavar="RUN",
                    help="train from the networks of this run folder or checkpoint (`train --init`; a width 0.25 run "
                         "at 64x208), the rows named <footage>+prior (default: from scratch)")
    ap.add_argument("--out", default="runs/own-footage")
    ap.add_argument("--results", default=None, help="also write results.csv and meta.json here (e.g. results/own-footage)")
    a = ap.parse_args(argv)
    init = Path(a.init).resolve() if a.init else None
    if init is not None and not init.exists(): ap.error(f"--init {a.init}: no such run folder or checkpoint")
    missing = eval_flags_missing()
    if missing:
        print(f"epipolar-sfm eval-depth does not take {' '.join(missing)}, which the eval step needs", file=sys.stderr)
        return 2
    import pandas as pd
    out = Path(a.out); out.mkdir(parents=True, exist_ok=True)
    recipe = readme_recipe()
    t0, rows, cached_s = time.time(), [], 0.0
    for name in a.footage:
        done = (out / footage_label(name, init) / "eval.json").is_file()
        try: rows.append(run_footage(name, out, a.steps, recipe, init))
        except (FileNotFoundError, RuntimeError) as e: print(f"{name}: {e}", file=sys.stderr); continue
        if done: cached_s += 60 * float(rows[-1]["minutes"])    # trained by an earlier invocation: its training time
    if not rows: return 1
    df = pd.DataFrame(rows)
    cols = ["footage", "followers", "pasted_share", "loss", "steps", "minutes", "abs_rel_unfilled", "abs_rel_filled",
            "abs_rel_valid", "const_abs_rel", "const_abs_rel_valid", "abs_rel_valid_scaled", "const_abs_rel_valid_scaled",
            "valid_share", "filled_share"]
    print(df[[c for c in cols if c in df]].to_string(index=False))
    folders = [out] + ([Path(a.results)] if a.results else [])
    _write_results(df, folders)
    cmd = ("python bench/own_footage.py --out runs/own-footage" + (f" --results {a.results}" if a.results else "")
           + (f" --init {a.init}" if a.init else ""))
    write_meta(folders, dict(kind="own-footage", preset=dict(size=[64, 208], steps=a.steps, width=0.25, lr=1e-3, threads=1,
                                                            parallel=1, init=a.init)), cmd,
               time.time() - t0 + cached_s, shlex.join([Path(sys.argv[0]).as_posix(), *(argv or sys.argv[1:])]),
               SimpleNamespace(threads=1, parallel=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
