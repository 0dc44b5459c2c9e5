#!/usr/bin/env bash
# The GPU check (multi-GPU training, compile, AMP), sized for one 8-minute device call (each part has its own time cap, ~7.5 min
# in all at worst). Run from the repository root on a CUDA machine:
#
#     bash benchmarks/gpu_check.sh [OUT_DIR]
#
# For the full config (configs/sbmvtrack.yaml, E-SpikeFormer-10M, 128/256) at 16 pairs per GPU it measures
# training pairs/s, the data wait and peak GPU memory for fp32, bf16 and fp16 + GradScaler, bf16 with
# train.compile on, the CUDA syncs per training step (tiny config), model-only and end-to-end tracking FPS
# (sbmvtrack profile), and, when 2 GPUs exist, a 2-process NCCL run with SyncBN. It prints ONE JSON object on
# stdout (every part's result, or its error and the tail of its log); the logs stay in OUT_DIR.
set -uo pipefail
PY=${PYTHON:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
OUT_DIR=${1:-$(mktemp -d /tmp/gpu_check.XXXXXX)}
mkdir -p "$OUT_DIR"
DATA="$OUT_DIR/synthetic"
CONFIG=configs/sbmvtrack.yaml
WORKERS=${WORKERS:-6}
T0=$(date +%s)

# part NAME SECONDS COMMAND...: run with a time cap; stdout (one JSON object) to NAME.json, stderr to NAME.log
part() {
    local name=$1 cap=$2
    shift 2
    echo "[gpu_check] $name (cap ${cap}s, at $(( $(date +%s) - T0 ))s)" >&2
    timeout --kill-after=10 "$cap" "$@" >"$OUT_DIR/$name.json" 2>"$OUT_DIR/$name.log"
    echo $? >"$OUT_DIR/$name.rc"
}

part data 60 "$PY" -c "
from pathlib import Path
from sbmvtrack.data.synthetic.writer import BenchmarkPlan, generate_synthetic
generate_synthetic(Path('$DATA'), BenchmarkPlan(n_train=12, n_test=0, seed=0, train_frames=80), workers=8)
print('{}')"

TRAIN=(benchmarks/bench_train.py --config "$CONFIG" --device cuda --batch 16 --workers "$WORKERS"
       --data "$DATA/train" --steps 20 --warmup 5 --log-every 5)
part train_fp32 55 "$PY" "${TRAIN[@]}" --amp off --run-dir "$OUT_DIR/run_fp32"
part train_bf16 55 "$PY" "${TRAIN[@]}" --amp bf16 --run-dir "$OUT_DIR/run_bf16"
part train_fp16 55 "$PY" "${TRAIN[@]}" --amp fp16 --run-dir "$OUT_DIR/run_fp16"
part train_bf16_compile 150 "$PY" "${TRAIN[@]}" --amp bf16 --compile --run-dir "$OUT_DIR/run_bf16_compile"
part syncs 45 "$PY" benchmarks/check_syncs.py --data "$DATA/train" --amp bf16
part profile 60 "$PY" -m sbmvtrack.cli profile "$CONFIG" --json --device cuda --runs 50 --tracking-frames 100
GPUS=$("$PY" -c "import torch; print(torch.cuda.device_count())" 2>/dev/null || echo 0)
if [ "${GPUS:-0}" -ge 2 ]; then
    part ddp_nccl_2gpu 90 "$PY" -m torch.distributed.run --standalone --nproc_per_node 2 "${TRAIN[@]}" \
        --amp bf16 --sync-bn --run-dir "$OUT_DIR/run_ddp"
fi

"$PY" - "$OUT_DIR" "$GPUS" "$T0" <<'PYEOF'
import json, sys, time
from pathlib import Path

out, gpus, t0 = Path(sys.argv[1]), int(sys.argv[2] or 0), int(sys.argv[3])
result = {"check": "gpu_check", "gpus": gpus, "out_dir": str(out)}
try:
    import torch
    result.update(torch=torch.__version__, cuda=torch.version.cuda,
                  device=torch.cuda.get_device_name(0) if torch.cuda.is_available() else None)
except Exception as err:  # report, never hide
    result["torch_error"] = repr(err)
for rc in sorted(out.glob("*.rc")):
    name, code = rc.stem, int(rc.read_text().strip() or -1)
    text = (out / f"{name}.json").read_text().strip()
    entry = {"rc": code}
    try:
        entry["result"] = json.loads(text) if text else None
    except json.JSONDecodeError:
        entry["stdout_tail"] = text[-1500:]
    if code != 0:
        entry["error"] = "timed out" if code in (124, 137) else f"exit {code}"
        entry["log_tail"] = (out / f"{name}.log").read_text(errors="replace")[-1500:]
    result[name] = entry
result["seconds"] = int(time.time()) - t0
print(json.dumps(result, indent=1))
PYEOF
