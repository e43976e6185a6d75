"""bench/time_to_accuracy.py: where a held-out Abs Rel comes from (`error_shares`), against a direct float64 count."""
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import time_to_accuracy as tta  # noqa: E402


def _world(rng, n=5, H=12, W=20):
    "Samples as the bench's val_dataset gives them: true depth (some sky), a moving mask, a target image."
    out = []
    for _ in range(n):
        g = rng.uniform(2.0, 60.0, (1, H, W)).astype(np.float32)
        g[:, :2] = 0.0                                                     # sky: no true depth
        mv = np.zeros((1, H, W), bool); mv[:, 5:9, 3:8] = True
        out.append(dict(tgt=torch.rand(3, H, W), gt_depth=torch.from_numpy(g), moving=torch.from_numpy(mv)))
    return out


def test_error_shares_match_a_direct_count():
    rng = np.random.default_rng(0)
    ds = _world(rng)
    noise = {i: rng.uniform(0.5, 2.0, (12, 20)) for i in range(len(ds))}
    pred = [torch.from_numpy((s["gt_depth"][0].numpy() * noise[i]).astype(np.float32))[None] for i, s in enumerate(ds)]
    calls = iter(range(len(ds)))

    def depth_fn(b):                                                        # batch of the test's predictions in order
        return torch.stack([pred[next(calls)] for _ in range(b["tgt"].shape[0])])

    r = tta.error_shares(depth_fn, ds, batch_size=2)
    # the direct count: per image, median scaling over the pixels with depth, then sums over the subset
    per_img, sub = [], {k: [0.0, 0, 0] for k, _ in tta.SUBSETS}
    for s, p in zip(ds, pred):
        g, p, mv = s["gt_depth"][0].numpy().astype(np.float64), p[0].numpy().astype(np.float64), s["moving"][0].numpy()
        m = g > 1e-3
        p = p * np.median(g[m]) / np.median(p[m])
        e = np.abs(g - p)[m] / g[m]
        per_img.append(e.mean())
        for k, sel in (("moving-car pixels", mv[m]), ("nearer than 10 m", g[m] < 10), ("10 to 30 m", (g[m] >= 10) & (g[m] < 30)),
                       ("beyond 30 m", g[m] >= 30)):
            sub[k][0] += e[sel].sum(); sub[k][1] += sel.sum(); sub[k][2] += m.sum()
    score = np.mean(per_img)
    for k, (esum, n, total) in sub.items():
        assert abs(r[f"held-out, {k}: share of the pixels"] - n / total) < 1e-12, k
        assert abs(r[f"held-out, {k}: Abs Rel"] - esum / n) < 1e-6 * (esum / n), k
        # every image has the same number of pixels with depth, so the share is the subset's error over all errors
        assert abs(r[f"held-out, {k}: share of the score"] - esum / total / score) < 1e-6, k
    ranges = sum(r[f"held-out, {k}: share of the score"] for k in ("nearer than 10 m", "10 to 30 m", "beyond 30 m"))
    assert abs(ranges - 1.0) < 1e-9, ranges
    assert 0 < r["held-out, moving-car pixels: share of the pixels"] < 1
