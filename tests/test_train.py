"""Training end to end in separate processes: SIGKILL in the middle of a run and resume (bit-identical weights),
two DDP processes (gloo, CPU) against one process with the same global batch, and `predict` on real KITTI frames."""
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from epipolar_sfm.core import fixture

SIZE = (64, 208)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from epipolar_sfm.data import KittiOdometry
    from epipolar_sfm.prepare import build_cache
    from epipolar_sfm.synthetic import make_synthetic_dataset
    root = tmp_path_factory.mktemp("world")
    make_synthetic_dataset(root, n_sequences=1, n_frames=10, size=SIZE, seed=1, progress=False)
    for seq in KittiOdometry(root).sequences: build_cache(seq, size=SIZE, workers=1, progress=False)
    return root


STEPS = 12                      # 3 epochs of the world's 4 batches; checkpoints every 2 steps


@pytest.fixture(scope="module")
def full_run(world, tmp_path_factory):
    "The uninterrupted run, in a process of its own (workers=0): the reference of the kill-and-resume tests."
    out = tmp_path_factory.mktemp("full") / "run"
    subprocess.run([sys.executable, "-c", _script(_cfg(world, out, steps=STEPS, ckpt_every=2))], check=True, env=_env(), timeout=300)
    return out


def _cfg(world, out, **kw):
    d = dict(data=str(world), size=list(SIZE), batch_size=2, net={"width": 0.125}, workers=0, progress=False,
             tensorboard="off", log_every=1, out=str(out))
    d.update(kw)
    return d


def _script(cfg: dict, dump: bool = False) -> str:
    return textwrap.dedent(f"""
        import json, os, torch
        from epipolar_sfm.config import TrainConfig
        from epipolar_sfm.trainer import train
        torch.set_num_threads(1)
        run, nets = train(TrainConfig.from_dict(json.loads({json.dumps(json.dumps(cfg))})), return_nets=True)
        if {dump}:
            torch.save(nets.state_dict(), os.path.join({cfg['out']!r}, f"rank{{os.environ.get('RANK', '0')}}.pt"))
    """)


def _env():
    return dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def _weights(run):
    from epipolar_sfm.checkpoints import read_checkpoint
    ck = read_checkpoint(Path(run) / "checkpoints" / "last.pt")
    return ck, {f"{n}.{k}": v for n in ("depth_net", "pose_net") for k, v in ck[n].items()}


def test_sigkill_resume_is_bit_identical(world, full_run, tmp_path):
    cut = _cfg(world, tmp_path / "cut", steps=STEPS, ckpt_every=2)
    p = subprocess.Popen([sys.executable, "-c", _script(cut)], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    target = tmp_path / "cut" / "checkpoints" / "step_00000004.pt"
    t0 = time.time()
    while not target.exists() and p.poll() is None and time.time() - t0 < 240: time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be killed: " + p.stderr.read().decode()[-500:]
    p.send_signal(signal.SIGKILL); p.wait()
    ck, _ = _weights(tmp_path / "cut")
    assert 4 <= ck["step"] < STEPS                     # killed in the middle, a checkpoint survived
    subprocess.run([sys.executable, "-c", _script(cut)], check=True, env=_env(), timeout=300)   # the same command
    a, wa = _weights(full_run)
    b, wb = _weights(tmp_path / "cut")
    assert a["step"] == b["step"] == STEPS
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa), [k for k in wa if not torch.equal(wa[k], wb[k])][:5]
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(sa[i][n], sb[i][n]) for i in sa for n in sa[i])
    import pandas as pd
    la, lb = pd.read_csv(full_run / "log.csv"), pd.read_csv(tmp_path / "cut" / "log.csv")
    assert la.step.tolist() == lb.step.tolist()        # no step logged twice
    np.testing.assert_array_equal(la.total.values, lb.total.values)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0)); return s.getsockname()[1]


def test_ddp_two_processes_match_one(world, tmp_path):
    # no batch norm: on CPU (gloo) PyTorch has no SyncBatchNorm, so BN statistics would be per process
    net = {"width": 0.125, "batch_norm": False, "pose_batch_norm": False}
    one = _cfg(world, tmp_path / "one", steps=3, batch_size=4, net=net, precision="fp32")
    two = _cfg(world, tmp_path / "two", steps=3, batch_size=4, net=net, precision="fp32")
    (tmp_path / "two").mkdir()
    subprocess.run([sys.executable, "-c", _script(one, dump=True)], check=True, env=_env(), timeout=300)
    script = tmp_path / "ddp.py"
    script.write_text(_script(two, dump=True))
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
                        "--master_port", str(_free_port()), str(script)], env=_env(), timeout=300, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    w0, w1 = torch.load(tmp_path / "two" / "rank0.pt"), torch.load(tmp_path / "two" / "rank1.pt")
    w = torch.load(tmp_path / "one" / "rank0.pt")
    assert all(torch.equal(w0[k], w1[k]) for k in w0)          # both ranks hold the same weights
    # Adam moves every weight by about lr per step whatever the gradient's size, so compare in units of lr: the
    # two runs differ only by the order of float sums (the all-reduce), not by what they compute. One exception is
    # allowed for: at step 1 Adam moves each weight by lr * g / |g|, so a weight whose gradient nearly cancels over the
    # batch can take the other sign from a rounding difference (measured: 30 of 523k weights beyond 0.05 lr, the
    # largest 0.36 lr, with paired_init at seed 0); the bulk must agree and no weight may move more than Adam allows
    diffs = torch.cat([((w0[k] - w[k]).abs() / 2e-4).flatten() for k in w if w[k].is_floating_point()])
    print("difference in units of lr: median, 99.9%, max:", [round(float(diffs.quantile(q)), 5) for q in (0.5, 0.999)], float(diffs.max()))
    assert float(diffs.quantile(0.999)) < 0.05 and float(diffs.median()) < 1e-3
    assert float(diffs.max()) <= 2 * 3 + 1e-3            # 3 steps of at most about lr each, in opposite directions
    import pandas as pd
    l1, l2 = pd.read_csv(tmp_path / "one" / "log.csv"), pd.read_csv(tmp_path / "two" / "log.csv")
    np.testing.assert_allclose(l1[l1.kind == "train"].total.values, l2[l2.kind == "train"].total.values, rtol=1e-5)


@pytest.mark.skipif(fixture("kitti_odometry") is None, reason="shared KITTI fixture absent")
def test_predict_on_kitti_frames(world, tmp_path):
    from epipolar_sfm.config import TrainConfig
    from epipolar_sfm.inference import cli_predict
    from epipolar_sfm.trainer import train
    run = train(TrainConfig.from_dict(_cfg(world, tmp_path / "run", steps=2)))
    frames = sorted(fixture("kitti_odometry").rglob("image_0/*.png"))[:2]
    out = tmp_path / "pred"
    r = subprocess.run([sys.executable, "-c", "import sys; from epipolar_sfm.inference import cli_predict; sys.exit(cli_predict(sys.argv[1:]))",
                        str(run), *map(str, frames), "--out", str(out), "--no-progress"], env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    for f in frames:
        d = np.load(out / f"{f.stem}_depth.npy")
        assert d.shape == (370, 1226) and np.isfinite(d).all() and (d > 0).all()
        assert (out / f"{f.stem}_disp.png").is_file()


def _train_cli(cfg: dict, tmp_path, name: str) -> list:
    "The command `epipolar-sfm train --config FILE` of `cfg` (the file written under tmp_path)."
    p = tmp_path / f"{name}.json"
    p.write_text(json.dumps(cfg))
    return ["epipolar-sfm", "train", "--config", str(p)]


def test_damaged_last_checkpoint_resumes_from_the_step_file(world, full_run, tmp_path):
    "SIGKILL mid-run with a persistent DataLoader worker, last.pt cut short: the rerun gives the in-process run's weights."
    cut = _cfg(world, tmp_path / "cut", steps=STEPS, ckpt_every=2, workers=1)   # a persistent DataLoader worker too
    p = subprocess.Popen(_train_cli(cut, tmp_path, "cut"), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    target = tmp_path / "cut" / "checkpoints" / "step_00000006.pt"
    t0 = time.time()
    while not target.exists() and p.poll() is None and time.time() - t0 < 240: time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be damaged: " + p.stderr.read().decode()[-500:]
    last = tmp_path / "cut" / "checkpoints" / "last.pt"
    assert last.stat().st_ino != target.stat().st_ino          # last.pt is a file of its own, not a link
    p.send_signal(signal.SIGKILL); p.wait()
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 3])                  # a copy cut short, as by a full disk
    r = subprocess.run(_train_cli(cut, tmp_path, "cut"), env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    warning = [line for line in r.stderr.splitlines() if "moved aside" in line]
    print(warning[0])
    assert len(warning) == 1 and "last.pt: not a readable checkpoint" in warning[0] and "resuming from" in warning[0]
    assert list((tmp_path / "cut" / "checkpoints" / "damaged").iterdir())
    a, wa = _weights(full_run)
    b, wb = _weights(tmp_path / "cut")
    assert a["step"] == b["step"] == STEPS
    assert all(torch.equal(wa[k], wb[k]) for k in wa), [k for k in wa if not torch.equal(wa[k], wb[k])][:5]


def test_a_second_writer_of_a_run_folder_stops(world, tmp_path):
    first = _cfg(world, tmp_path / "run", steps=10_000, ckpt_every=10_000)
    p = subprocess.Popen(_train_cli(first, tmp_path, "first"), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    lock = tmp_path / "run" / ".lock"
    t0 = time.time()
    while not (lock.exists() and lock.read_text()) and p.poll() is None and time.time() - t0 < 120: time.sleep(0.05)
    assert p.poll() is None, p.stderr.read().decode()[-500:]
    try:
        r = subprocess.run(_train_cli(first, tmp_path, "second"), env=_env(), capture_output=True, text=True, timeout=120)
        print(r.stderr.strip())
        assert r.returncode == 1
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and f"{tmp_path / 'run'}: in use by another process (pid {p.pid} " in lines[0], lines
    finally:
        p.send_signal(signal.SIGKILL); p.wait()
    # the holder was killed: its lock is taken over (one warning), and the run continues
    again = _cfg(world, tmp_path / "run", steps=2)
    r = subprocess.run(_train_cli(again, tmp_path, "again"), env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"taking over the lock left by pid {p.pid}" in r.stderr, r.stderr[-2000:]
    assert lock.read_text() == ""
