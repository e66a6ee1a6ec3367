#!/usr/bin/env bash
# The GPU figures for benchmarks/RESULTS.md, in one run of under 10 minutes on one GPU.
#
#   bash benchmarks/gpu_check.sh [OUT_DIR]        # default OUT_DIR: $OUT if set, else benchmarks/gpu_results
#
# Needs the package installed with CUDA (pip install -e ".[gpu]"); PYTHON overrides the interpreter
# (default .venv/bin/python, else python3). Every step has its own time limit, so a slow compile costs
# that step only, and each step writes its JSON as soon as it has a row. The steps, most important first:
#   info            versions and devices (python -m hzd_mjx.info --json)
#   mjx_16384.json  MJX raw, closed loop and whole ES generations at batch 16384, gpu preset
#   mjx_4096.json   MJX raw and closed loop at 4096
#   mjx_1024.json   MJX closed loop at 1024
#   native_256.json the native backend at 256 on this machine's CPU cores, for comparison
#   latency.json    one robot's control step, JAX on the GPU machine's CPU and the export (numba)
#   train_gpu.json  3 generations of the gpu preset (the recipe on MJX) from scratch, as `python -m hzd_mjx.train`
#                   runs them: compile_s, seconds per generation, samples/s (from its metrics.jsonl)
# Each MJX measurement is a separate XLA compile (reported as compile_s, never inside a rate).
set -u
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
DIR=${1:-${OUT:-benchmarks/gpu_results}}
mkdir -p "$DIR"
# MJX's documentation recommends Triton GEMMs on NVIDIA GPUs.
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_triton_gemm_any=true"
START=$(date +%s)

step() {  # step NAME SECONDS COMMAND...
  local name=$1 limit=$2
  shift 2
  echo "== $name (limit ${limit}s, $(( $(date +%s) - START ))s elapsed)" >&2
  timeout --kill-after=5 "$limit" "$@"
  local rc=$?
  [ $rc -eq 0 ] || echo "== $name: exit status $rc (124: time limit)" >&2
}

step info 30 "$PY" -m hzd_mjx.info --json --variant feet >"$DIR/info.json"
"$PY" -c "import jax, sys; d = jax.devices()[0]; print('jax device:', d.platform, d.device_kind); sys.exit(d.platform == 'cpu')" >&2 \
  || echo "== warning: JAX sees no GPU; the MJX figures below are CPU figures" >&2

MJX=(benchmarks/throughput.py --backend mjx --config gpu --episode-steps 200 --repeats 2)
step mjx_16384 190 "$PY" "${MJX[@]}" --batch 16384 --json "$DIR/mjx_16384.json"
step mjx_4096 100 "$PY" "${MJX[@]}" --batch 4096 --measure raw closed --json "$DIR/mjx_4096.json"
step mjx_1024 55 "$PY" "${MJX[@]}" --batch 1024 --measure closed --json "$DIR/mjx_1024.json"
step native_256 45 "$PY" benchmarks/throughput.py --backend native --config cpu --batch 256 --episode-steps 500 \
  --repeats 2 --measure raw replay closed --json "$DIR/native_256.json"
step latency 25 "$PY" benchmarks/latency.py --ticks 5000 --repeats 2 --json "$DIR/latency.json"
step train_gpu 150 "$PY" -m hzd_mjx.train --config gpu --no-progress --run-dir "$DIR/train_gpu" \
  train.num_generations=3 train.checkpoint_every=3
"$PY" - "$DIR/train_gpu/metrics.jsonl" >"$DIR/train_gpu.json" <<'PYEOF' || echo "== train_gpu: no metrics" >&2
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
keys = ("generation", "compile_s", "wall_s", "samples", "samples_per_s", "mean_return", "mean_length_steps")
print(json.dumps({"preset": "gpu", "generations": [{k: row.get(k) for k in keys} for row in rows]}, indent=1))
PYEOF
echo "== done in $(( $(date +%s) - START ))s; JSON in $DIR" >&2
