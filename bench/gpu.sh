#!/usr/bin/env bash
# KITTI at full size on a GPU, in under 10 minutes, into one folder (OUT, default results/kitti-size/gpu/):
#   1. step.jsonl:   the training step alone (bench/step.py --device cuda: fp32 and bf16, NCHW and channels_last, eager
#                    and torch.compile; batch 4 at 416x128, synthetic tensors), at most STEP_S seconds
#   2. measure/:     bench/kitti_size.py --measure at FRACTION (default 0.02: preparing the whole split takes hours, see
#                    results/kitti-size), stages fabricate, prepare (all cores), index and loader (LOADER_WORKERS
#                    processes): the loader's snippets/s alone; the full tree (links only) is fabricated too (tree.txt)
#   3. train/:       `epipolar-sfm train` of `final` at 416x128 for STEPS steps (2,000) or TRAIN_MIN minutes, under
#                    `torchrun --nproc_per_node NPROC` on the tree of step 2; log.csv holds its snippets/s
#   4. summary.txt:  the step's, the loader's and train's snippets/s side by side
# Without a GPU (no nvidia-smi, or torch.cuda.is_available() False) it says so and exits 0.
#
# DDP: `train` starts a process group (NCCL on CUDA) only when WORLD_SIZE > 1 (train._start_distributed), so with
# NPROC=1 torchrun runs it as a single process, without DDP or NCCL; NPROC=2 on a 2-GPU machine exercises both
# (NCCL refuses two ranks on one GPU).
#
#   bash bench/gpu.sh          env: OUT FRACTION STEPS TRAIN_MIN NPROC LOADER_WORKERS STEP_S PYTHON
set -u
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
OUT=${OUT:-results/kitti-size/gpu}
FRACTION=${FRACTION:-0.02}
STEPS=${STEPS:-2000}
TRAIN_MIN=${TRAIN_MIN:-3}
NPROC=${NPROC:-1}
LOADER_WORKERS=${LOADER_WORKERS:-8}
STEP_S=${STEP_S:-120}

if ! command -v nvidia-smi >/dev/null 2>&1; then
  echo "bench/gpu.sh: no GPU here (nvidia-smi not found): nothing to measure"; exit 0
fi
if ! "$PY" -c 'import torch; assert torch.cuda.is_available()' >/dev/null 2>&1; then
  echo "bench/gpu.sh: no GPU here (torch.cuda.is_available() is False for $PY): nothing to measure"; exit 0
fi

mkdir -p "$OUT"
t0=$(date +%s)
{ nvidia-smi; "$PY" -c 'import torch; print("torch", torch.__version__, "cuda", torch.version.cuda, torch.cuda.get_device_name(0))';
  echo "cores $(nproc)"; } > "$OUT/device.txt" 2>&1
echo "bench/gpu.sh: $(tail -2 "$OUT/device.txt" | head -1)"

echo "1. the step (bench/step.py, at most ${STEP_S} s)"
timeout "$STEP_S" "$PY" bench/step.py --device cuda --dtypes fp32,bf16 --formats nchw,channels_last --compile \
  --iters 20 --warmup 5 --rounds 1 --no-peer > "$OUT/step.jsonl" 2> "$OUT/step.err"
echo "   exit $? ($(grep -c '^{' "$OUT/step.jsonl") configurations timed)"

echo "2. the tree and the loader at fraction $FRACTION (prepare on $(nproc) cores)"
timeout 45 "$PY" bench/kitti_size.py --out runs/kitti-size/tree --fraction 1 > "$OUT/tree.txt" 2>&1 \
  || echo "   the full tree was not finished in 45 s (see $OUT/tree.txt)"
timeout 180 "$PY" bench/kitti_size.py --measure --fraction "$FRACTION" --stages fabricate prepare index loader \
  --threads 0 --loader-workers "$LOADER_WORKERS" --loader-batches 100 --device cuda \
  --results "$OUT/measure" > "$OUT/measure.txt" 2>&1
echo "   exit $?"

PCT=$("$PY" -c "import sys; print(f'{100 * float(sys.argv[1]):g}pct')" "$FRACTION")
RAW=runs/kitti-size/tree-$PCT/raw
echo "3. train final at 416x128: $STEPS steps or $TRAIN_MIN min, torchrun --nproc_per_node $NPROC"
rm -rf runs/kitti-size/gpu-train
timeout 230 "$PY" -m torch.distributed.run --standalone --nproc_per_node "$NPROC" -m epipolar_sfm.studies.cli train \
  --data "$RAW" --variant final --size 128 416 --steps "$STEPS" --time-limit-min "$TRAIN_MIN" \
  --workers "$LOADER_WORKERS" --device cuda --log-every 50 --ckpt-every 100000 --no-progress --tensorboard off \
  --out runs/kitti-size/gpu-train > "$OUT/train.txt" 2>&1
echo "   exit $?"
mkdir -p "$OUT/train"
cp runs/kitti-size/gpu-train/log.csv runs/kitti-size/gpu-train/config.json "$OUT/train/" 2>/dev/null

"$PY" - "$OUT" <<'EOF' | tee "$OUT/summary.txt"
import csv, json, sys
from pathlib import Path
out = Path(sys.argv[1])
steps = [json.loads(l) for l in (out / "step.jsonl").read_text().splitlines() if l.startswith("{")] if (out / "step.jsonl").is_file() else []
for r in steps:
    print(f"step   {r['dtype']:5s} {r['memory_format']:13s} compile={r['compile']!s:5s} {r['ms_per_step']:8.1f} ms  {r['snippets_per_s']:8.1f} snippets/s")
m = out / "measure" / "stages.csv"
for r in (csv.DictReader(open(m)) if m.is_file() else []):
    if r["stage"] == "loader": print(f"loader {r['note']}")
    elif r["stage"] in ("prepare", "index"): print(f"{r['stage']:6s} {r['units']} {r['unit']}s in {float(r['wall_s']):.0f} s")
lg = out / "train" / "log.csv"
rows = [r for r in csv.DictReader(open(lg)) if r["kind"] == "train"] if lg.is_file() else []
if len(rows) > 1:
    a, b = rows[1], rows[-1]
    sps = (int(b["step"]) - int(a["step"])) / (float(b["elapsed_s"]) - float(a["elapsed_s"]))
    print(f"train  {b['step']} steps, {sps:.2f} steps/s = {4 * sps:.1f} snippets/s (batch 4) after step {a['step']}")
else: print("train  no log rows (see train.txt)")
EOF
echo "bench/gpu.sh: done in $(( $(date +%s) - t0 )) s; $OUT"
