"""Five-point benchmarks on the real KITTI odometry slice (shared/fixtures/kitti_odometry, sequence 06).

    python bench/fivepoint.py                 # speed: cache build (1, 2 workers) vs a naive loop; bad-pair times
                                              # (--resolutions: also 613x185 and 1226x370; --spawn; --repeat N)
    python bench/fivepoint.py --accuracy      # accuracy: OpenCV estimator x threshold x resolution (OpenCV's calls
                                              # directly: run it in a venv with another OpenCV to compare versions)
    python bench/fivepoint.py --choose-size   # which resolution to estimate E at: accuracy against the true poses
                                              # (odometry slice, strides 1 and 3) and pairs/s, one process, per width
    python bench/fivepoint.py --stress        # count OpenCV exceptions over many pairs (offsets up to +-5), RANSAC and MAGSAC

The machine is shared and noisy: compare the numbers of one run, not across runs.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from epipolar_sfm.essential_cache import odometry_intrinsics  # noqa: E402
from epipolar_sfm.fivepoint import resize_gray, scale_K  # noqa: E402
from epipolar_sfm.geometry import rotation_error, translation_direction_error  # noqa: E402
from epipolar_sfm.kitti import read_poses  # noqa: E402

FIX = Path(os.environ.get("EPIPOLAR_SFM_SHARED", HERE.parent.parent / "shared")) / "fixtures" / "kitti_odometry"
SEQ = FIX / "sequences" / "06"
SIZE = (128, 416)


def load_fixture():
    if not SEQ.is_dir(): sys.exit(f"fixture not found: {SEQ}")
    frames = sorted((SEQ / "image_0").glob("*.png"))
    return frames, odometry_intrinsics(SEQ, "image_0"), read_poses(FIX / "poses" / "06.txt")


def read(f, size): return resize_gray(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), size)
def rot_err(R1, R2): return np.degrees(rotation_error(R1, R2))
def dir_err(a, b): return np.degrees(translation_direction_error(a, b))


def bf_match(d1, d2, ratio=0.8, mutual=False):
    bf = cv2.BFMatcher(cv2.NORM_L2)
    m = [(a.queryIdx, a.trainIdx) for a, b in bf.knnMatch(d1, d2, k=2) if a.distance < ratio * b.distance]
    if mutual:
        back = {x.queryIdx: x.trainIdx for x in bf.match(d2, d1)}
        m = [(i, j) for i, j in m if back.get(j) == i]
    return np.array([i for i, _ in m], int), np.array([j for _, j in m], int)


def naive_pair(ft, fs, K, size, sift):
    "The naive loop's body: SIFT on both frames, brute-force ratio-0.8 matching, findEssentialMat + recoverPose."
    (kt, dt), (ks, ds) = sift.detectAndCompute(read(ft, size), None), sift.detectAndCompute(read(fs, size), None)
    i, j = bf_match(dt, ds)
    pt = np.float64([kt[k].pt for k in i]); ps = np.float64([ks[k].pt for k in j])
    E, mask = cv2.findEssentialMat(pt, ps, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    return cv2.recoverPose(E[:3], pt, ps, K, mask=mask)


def speed(args):
    from epipolar_sfm.essential_cache import build_essential_cache, snippet_pairs
    from epipolar_sfm.fivepoint import estimate_essential
    frames, K0, P = load_fixture()
    frames = frames * args.repeat if args.repeat > 1 else frames
    pairs = [(t, s) for t, s in snippet_pairs(len(frames), (-1, 1)) if abs(t - s) == 1]
    K = scale_K(K0, (370, 1226), SIZE)
    rows = []
    cv2.setNumThreads(1)
    sift = cv2.SIFT_create()
    n_naive = min(len(pairs), args.naive_pairs)
    t0 = time.perf_counter()
    for t, s in pairs[:n_naive]: naive_pair(frames[t], frames[s], K, SIZE, sift)
    dt = time.perf_counter() - t0
    rows.append(("naive loop (SIFT both frames per pair, BFMatcher, RANSAC), 1 process", n_naive, dt))
    cv2.setNumThreads(0)
    configs = [("cache, in-process (workers=0)", dict(workers=0)),
               ("cache, 1 worker process", dict(workers=1)),
               ("cache, 2 worker processes", dict(workers=2)),
               ("cache, 2 workers, symmetric=False (every direction estimated)", dict(workers=2, symmetric=False))]
    if args.spawn: configs.append(("cache, 2 workers, spawn start method", dict(workers=2, mp_context="spawn")))
    if args.resolutions:
        configs += [("cache, 2 workers, frames at 613x185 (half resolution)", dict(workers=2, size=(185, 613))),
                    ("cache, 2 workers, frames at 1226x370 (original resolution)", dict(workers=2, size=None))]
    for name, kw in configs:
        kw = dict(dict(size=SIZE), **kw)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            c = build_essential_cache(frames, K0, pairs, Path(tmp) / "c.npz", progress=False, **kw)
            dt = time.perf_counter() - t0
            assert c.ok.sum() >= 0.9 * len(pairs), c.summary()
        rows.append((name, len(pairs), dt))
    print(f"\nfive-point pairs per second, KITTI 06 slice at {SIZE[1]}x{SIZE[0]} ({len(frames)} frames, "
          f"adjacent pairs in both directions), OpenCV {cv2.__version__}, {os.cpu_count()} cores")
    print(f"{'':72s} {'pairs':>6s} {'seconds':>8s} {'pairs/s':>8s}")
    for name, n, dt in rows: print(f"{name:72s} {n:6d} {dt:8.2f} {n / dt:8.1f}")
    print("(cache times include starting the pool, reading PNGs, writing chunks and the final file)")

    # bad pairs: each kind must return ok=False quickly
    real = read(frames[10], SIZE)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, SIZE).astype(np.uint8)
    Rr = cv2.Rodrigues(np.array([0.003, 0.03, 0.0]))[0]
    rotated = cv2.warpPerspective(real, K @ Rr @ np.linalg.inv(K), (SIZE[1], SIZE[0]))
    full = cv2.imread(str(frames[10]), cv2.IMREAD_GRAYSCALE)
    bad = {"blank": (np.zeros(SIZE, np.uint8), real), "constant": (real, np.full(SIZE, 0.5, np.float32)),
           "identical": (real, real.copy()), "noise": (noise, rng.integers(0, 256, SIZE).astype(np.uint8)),
           "unrelated (frame vs noise)": (real, noise), "pure rotation": (real, rotated),
           "noise at 1226x370": (rng.integers(0, 256, full.shape).astype(np.uint8),
                                 rng.integers(0, 256, full.shape).astype(np.uint8))}
    print(f"\nbad pairs (estimate_essential, {SIZE[1]}x{SIZE[0]} unless stated)")
    print(f"{'kind':28s} {'ok':>5s} {'ms':>8s}  reason")
    for kind, (a, b) in bad.items():
        Kk = K0 if a.shape == full.shape else K
        estimate_essential(a, b, Kk)                                   # warm-up (SIFT construction)
        t0 = time.perf_counter(); r = estimate_essential(a, b, Kk); dt = time.perf_counter() - t0
        print(f"{kind:28s} {str(r.ok):>5s} {dt * 1e3:8.1f}  {r.reason}")


def accuracy(args):
    frames, K0, P = load_fixture()
    cv2.setNumThreads(1)
    sift = cv2.SIFT_create()
    print(f"OpenCV {cv2.__version__}: 50 adjacent pairs (t -> t+1) of KITTI 06, errors in degrees against poses/06.txt")
    print(f"{'resolution':11s} {'mutual':6s} {'method':7s} {'thr':>4s} | {'rot med':>7s} {'rot max':>7s} | "
          f"{'tdir med':>8s} {'mean':>6s} {'max':>6s} | {'fails':>5s} {'ms/est':>6s}")
    for size in (SIZE, (185, 613), None):
        K = scale_K(K0, (370, 1226), size)
        feats = []
        for f in frames:
            kp, d = sift.detectAndCompute(read(f, size), None)
            feats.append((np.float64([k.pt for k in kp]), d))
        for mutual in (False, True):
            M = [bf_match(feats[k][1], feats[k + 1][1], 0.8, mutual) for k in range(len(frames) - 1)]
            for name, meth in (("RANSAC", cv2.RANSAC), ("MAGSAC", cv2.USAC_MAGSAC)):
                for thr in (0.5, 1.0):
                    re, te, fails, tt = [], [], 0, 0.0
                    for k, (i, j) in enumerate(M):
                        pt, ps = feats[k][0][i], feats[k + 1][0][j]
                        T = np.linalg.inv(P[k + 1]) @ P[k]
                        t0 = time.perf_counter()
                        try:
                            E, mask = cv2.findEssentialMat(pt, ps, K, method=meth, prob=0.999, threshold=thr)
                            if E is None: raise cv2.error("no E")
                            _, R, t, _ = cv2.recoverPose(E[:3], pt, ps, K, mask=mask)
                        except cv2.error:
                            fails += 1; continue
                        finally: tt += time.perf_counter() - t0
                        re.append(rot_err(R, T[:3, :3])); te.append(dir_err(t.ravel(), T[:3, 3]))
                    res = f"{size[1]}x{size[0]}" if size else "1226x370"
                    print(f"{res:11s} {str(mutual):6s} {name:7s} {thr:4.1f} | {np.median(re):7.3f} {np.max(re):7.3f} | "
                          f"{np.median(te):8.3f} {np.mean(te):6.3f} {np.max(te):6.2f} | {fails:5d} {tt / len(M) * 1e3:6.1f}")


def stress(args):
    "Every pair (t, t+o), |o| <= 5, both directions, both resolutions: count OpenCV exceptions per method."
    frames, K0, P = load_fixture()
    cv2.setNumThreads(1)
    sift = cv2.SIFT_create()
    print(f"OpenCV {cv2.__version__}: OpenCV exceptions over all pairs with |t - s| <= 5")
    for size in (SIZE, None):
        K = scale_K(K0, (370, 1226), size)
        feats = [sift.detectAndCompute(read(f, size), None) for f in frames]
        feats = [(np.float64([k.pt for k in kp]), d) for kp, d in feats]
        pairs = [(t, t + o) for t in range(len(frames)) for o in range(-5, 6) if o and 0 <= t + o < len(frames)]
        M = {(t, s): bf_match(feats[t][1], feats[s][1]) for t, s in pairs}
        for name, meth in (("RANSAC", cv2.RANSAC), ("MAGSAC", cv2.USAC_MAGSAC)):
            for thr in (0.5, 1.0):
                errs, none, msgs = 0, 0, set()
                for t, s in pairs:
                    i, j = M[(t, s)]
                    try:
                        E, mask = cv2.findEssentialMat(feats[t][0][i], feats[s][0][j], K, method=meth, prob=0.999, threshold=thr)
                        if E is None: none += 1; continue
                        cv2.recoverPose(E[:3], feats[t][0][i], feats[s][0][j], K, mask=mask)
                    except cv2.error as e:
                        errs += 1; msgs.add(" ".join(str(e).split())[-90:])
                res = "416x128" if size else "1226x370"
                print(f"{res:9s} {name:7s} thr {thr:3.1f}: {errs} exceptions, {none} without E, in {len(pairs)} pairs "
                      f"{sorted(msgs)[:2]}", flush=True)


def choose_size(args):
    "Accuracy (median rotation / translation-direction error vs ground truth) and pairs/s at several widths."
    from epipolar_sfm.fivepoint import estimate_essential
    frames, K0, P = load_fixture()
    imgs = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in frames]
    H0, W0 = imgs[0].shape
    print(f"{'size':>9s} {'stride':>6s} {'ok':>7s} {'rot deg':>8s} {'dir deg':>8s} {'pairs/s':>8s}")
    for W in (208, 416, 640, 832, W0):
        size = None if W == W0 else (round(H0 * W / W0), W)
        for stride in (1, 3):
            pairs = [(t, t + stride) for t in range(0, len(frames) - stride, 2)]
            re_, te, ok = [], [], 0
            t0 = time.time()
            for a, b in pairs:
                r = estimate_essential(imgs[a], imgs[b], K0, size=size)
                if not r.ok: continue
                ok += 1
                T = np.linalg.inv(P[b]) @ P[a]                     # T_{t->s}: target a into source b
                re_.append(rot_err(r.R, T[:3, :3])); te.append(dir_err(r.t, T[:3, 3]))
            dt = time.time() - t0
            tag = f"{W}x{size[0] if size else H0}"
            print(f"{tag:>9s} {stride:6d} {ok:3d}/{len(pairs):<3d} {np.median(re_) if re_ else float('nan'):8.3f} "
                  f"{np.median(te) if te else float('nan'):8.3f} {len(pairs) / dt:8.1f}", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--accuracy", action="store_true")
    ap.add_argument("--stress", action="store_true")
    ap.add_argument("--choose-size", action="store_true", help="accuracy and pairs/s per resolution (the default of prepare)")
    ap.add_argument("--spawn", action="store_true", help="also time the spawn start method")
    ap.add_argument("--resolutions", action="store_true", help="also time the cache at 613x185 and 1226x370")
    ap.add_argument("--repeat", type=int, default=1, help="repeat the 51 frames N times (a longer run)")
    ap.add_argument("--naive-pairs", type=int, default=100, help="pairs timed for the naive loop")
    a = ap.parse_args()
    if a.choose_size: choose_size(a)
    elif a.accuracy: accuracy(a)
    elif a.stress: stress(a)
    else: speed(a)
