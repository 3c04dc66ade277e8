#!/usr/bin/env bash
# The whole paper on one GPU (`python -m textile_mjx reproduce --profile gpu`) on a machine that
# has jax with CUDA but no package index (the other dependencies install from .whl/):
#
#   OUT=dir [SEEDS=5] [WAIT=560] [MPS=1] [ARGS=...] bash scripts/gpu_reproduce.sh
#
# MPS=1 starts the CUDA Multi-Process Service first (nvidia-cuda-mps-control -d), so that the
# kernels of the experiments' processes run on the card at once instead of in turns.
# The reproduce runs in a process session of its own (setsid) in $REP (default
# /tmp/reproduce), so it outlives a command cut short; this script waits for it at most WAIT
# seconds, and a second call on the same machine waits for the same process again (or resumes
# it, if it is gone unfinished). Every 30 s and at the end, $OUT gets: reproduce.log, the
# report as report.tgz, each run's small files (metrics, selection, experiment, and
# baselines.json) as runs.tgz, each experiment's eval.json files as evals-<experiment>.tgz (no
# checkpoints or policies), and the card's memory and utilisation every 5 s (smi.csv).
set -u
OUT=${OUT:-gpu-out}; REP=${REP:-/tmp/reproduce}; WAIT=${WAIT:-560}; SEEDS=${SEEDS:-5}
mkdir -p "$OUT" "$REP"
SITE=${SITE:-/tmp/textile-site}
[ -d "$SITE/mujoco/mjx" ] || python3 -m pip install -q --no-index --no-deps --target "$SITE" \
  .whl/*.whl 2>&1 | grep -v WARNING
export PYTHONPATH="$SITE:$PWD" PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu --format=csv,noheader -l 5 \
  >>"$REP/smi.csv" 2>/dev/null &
SMI=$!

if [ "${MPS:-0}" = 1 ]; then
  export CUDA_MPS_PIPE_DIRECTORY=/tmp/mps-pipe CUDA_MPS_LOG_DIRECTORY=/tmp/mps-log
  mkdir -p "$CUDA_MPS_PIPE_DIRECTORY" "$CUDA_MPS_LOG_DIRECTORY"
  pgrep -x nvidia-cuda-mps-control >/dev/null || nvidia-cuda-mps-control -d \
    || { echo "MPS=1: nvidia-cuda-mps-control could not start"; exit 1; }
  echo "MPS on ($CUDA_MPS_PIPE_DIRECTORY)" | tee -a "$REP/reproduce.log"
fi

if ! pgrep -f "textile_mjx reproduce" >/dev/null; then
  echo "start $(date -u +%T)" | tee -a "$REP/reproduce.log"
  setsid nohup bash -c "start=\$(date +%s.%N); python3 -m textile_mjx reproduce --seeds $SEEDS \
    --profile gpu --out $REP --no-progress ${ARGS:-}; rc=\$?; end=\$(date +%s.%N); \
    echo \"reproduce exit \$rc after \$(python3 -c \"print(round(\$end - \$start, 1))\") s\"" \
    >>"$REP/reproduce.log" 2>&1 < /dev/null &
  sleep 2
fi

snapshot() {  # each archive under the 16 MiB a returned file may have
  grep -v -i warp "$REP/reproduce.log" >"$OUT/reproduce.log" 2>/dev/null
  cp "$REP/smi.csv" "$OUT/smi.csv" 2>/dev/null
  (cd "$REP" && tar czf "$OUT/.report.tgz" --exclude=runs --exclude='*.log' --exclude=smi.csv . \
    2>/dev/null) && mv "$OUT/.report.tgz" "$OUT/report.tgz"
  (cd "$REP" && { find runs -maxdepth 1 -name '*.json'; find runs -mindepth 3 -maxdepth 3 \
    \( -name metrics.jsonl -o -name selection.json -o -name experiment.json \); } \
    | tar czf "$OUT/.runs.tgz" -T - 2>/dev/null) && mv "$OUT/.runs.tgz" "$OUT/runs.tgz"
  for d in "$REP"/runs/*/; do  # one archive per experiment: all twelve in one pass 16 MiB
    e=$(basename "$d")
    (cd "$REP" && find "runs/$e" -name eval.json | tar czf "$OUT/.evals-$e.tgz" -T - \
      2>/dev/null) && mv "$OUT/.evals-$e.tgz" "$OUT/evals-$e.tgz"
  done
}
t0=$(date +%s)
while pgrep -f "textile_mjx reproduce" >/dev/null && [ $(( $(date +%s) - t0 )) -lt "$WAIT" ]; do
  sleep 10
  [ $(( ($(date +%s) - t0) % 30 )) -lt 10 ] && snapshot
done
snapshot
kill $SMI 2>/dev/null
tail -40 "$OUT/reproduce.log"
pgrep -f "textile_mjx reproduce" >/dev/null && echo "still running after ${WAIT} s"
exit 0
