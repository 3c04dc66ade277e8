#!/usr/bin/env bash
# The whole paper on one GPU (`python -m textile_mjx reproduce --profile P`) on a machine that
# has jax with CUDA but no package index (the other dependencies install from .whl/):
#
#   OUT=dir [PROFILES="paper:10 gpu:5"] [WAIT=560] [MPS=1] [ARGS=...] bash scripts/gpu_reproduce.sh
#
# PROFILES: the reproduces to run one after the other, PROFILE:SEEDS each (default "gpu:5"),
# each into $REP/PROFILE (default REP=/tmp/reproduce); ARGS go to every one (e.g.
# --no-baselines). MPS=1 starts the CUDA Multi-Process Service first (nvidia-cuda-mps-control
# -d), so that the kernels of the experiments' processes run on the card at once instead of in
# turns. The chain runs in a process session of its own (setsid), so it outlives a command cut
# short; this script waits for it at most WAIT seconds, and a second call on the same machine
# waits for the same chain again. Every 30 s and at the end, $OUT gets: reproduce.log (the
# host's CPU, the card, each reproduce's lines and wall-clock), the card's memory and
# utilisation every 5 s (smi.csv), and per profile runs-PROFILE.tgz (each run's metrics,
# selection, experiment and eval.json files, the last slimmed by scripts/slim_runs.py, and the
# reproduce's report files; no checkpoints or policies), split into runs-PROFILE.tgz and
# runs-PROFILE-2.tgz when one would pass 15 MiB.
set -u
OUT=${OUT:-gpu-out}; REP=${REP:-/tmp/reproduce}; WAIT=${WAIT:-560}
PROFILES=${PROFILES:-gpu:${SEEDS:-5}}
mkdir -p "$OUT" "$REP"
SITE=${SITE:-/tmp/textile-site}
[ -d "$SITE/mujoco/mjx" ] || python3 -m pip install -q --no-index --no-deps --target "$SITE" \
  .whl/*.whl 2>&1 | grep -v WARNING
export PYTHONPATH="$SITE:$PWD" PYTHONUNBUFFERED=1
LOG="$REP/reproduce.log"
if [ ! -f "$LOG" ]; then
  { lscpu | grep -m1 'Model name'; echo "cores: $(nproc)"
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null
    python3 -c 'import jax; print("jax", jax.__version__, jax.devices())'; } >>"$LOG" 2>&1
fi
nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu --format=csv,noheader -l 5 \
  >>"$REP/smi.csv" 2>/dev/null &
SMI=$!

if [ "${MPS:-0}" = 1 ]; then
  export CUDA_MPS_PIPE_DIRECTORY=/tmp/mps-pipe CUDA_MPS_LOG_DIRECTORY=/tmp/mps-log
  mkdir -p "$CUDA_MPS_PIPE_DIRECTORY" "$CUDA_MPS_LOG_DIRECTORY"
  pgrep -f nvidia-cuda-mps-control >/dev/null || nvidia-cuda-mps-control -d \
    || { echo "MPS=1: nvidia-cuda-mps-control could not start"; exit 1; }
  echo "MPS on ($CUDA_MPS_PIPE_DIRECTORY)" | tee -a "$LOG"
fi

if ! pgrep -f "gpu_reproduce_chain" >/dev/null; then
  chain=""
  for spec in $PROFILES; do
    p=${spec%%:*}; n=${spec##*:}
    chain+="echo \"reproduce $p: start \$(date -u +%T), $n seeds\"; s=\$(date +%s.%N); \
python3 -m textile_mjx reproduce --seeds $n --profile $p --out $REP/$p --no-progress ${ARGS:-}; \
rc=\$?; e=\$(date +%s.%N); echo \"reproduce $p exit \$rc after \$(python3 -c \"print(round(\$e - \$s, 1))\") s\"; "
  done
  echo "start $(date -u +%T): $PROFILES ${ARGS:-}" | tee -a "$LOG"
  setsid nohup bash -c ": gpu_reproduce_chain; $chain" >>"$LOG" 2>&1 < /dev/null &
  sleep 2
fi

XZ="xz -1 -T2"  # fast: a snapshot must not hold up the end of a call
snapshot() {  # each archive under the 16 MiB a returned file may have
  grep -v -i warp "$LOG" >"$OUT/reproduce.log" 2>/dev/null
  cp "$REP/smi.csv" "$OUT/smi.csv" 2>/dev/null
  for spec in $PROFILES; do
    p=${spec%%:*}; [ -d "$REP/$p" ] || continue
    python3 scripts/slim_runs.py "$REP/$p" "/tmp/slim/$p" 2>/dev/null
    (cd "/tmp/slim/$p" && find . -type f | sort >"/tmp/files-$p" \
      && tar -I "$XZ" -cf "$OUT/.runs-$p.tgz" -T "/tmp/files-$p") || continue
    if [ "$(stat -c %s "$OUT/.runs-$p.tgz")" -gt 15728640 ]; then  # two halves
      half=$(( $(wc -l <"/tmp/files-$p") / 2 ))
      head -n "$half" "/tmp/files-$p" >"/tmp/files-$p-1"
      tail -n +"$((half + 1))" "/tmp/files-$p" >"/tmp/files-$p-2"
      (cd "/tmp/slim/$p" && tar -I "$XZ" -cf "$OUT/.runs-$p.tgz" -T "/tmp/files-$p-1" \
        && tar -I "$XZ" -cf "$OUT/.runs-$p-2.tgz" -T "/tmp/files-$p-2") \
        && mv "$OUT/.runs-$p-2.tgz" "$OUT/runs-$p-2.tgz"
    fi
    mv "$OUT/.runs-$p.tgz" "$OUT/runs-$p.tgz"
  done
}
t0=$(date +%s)
while pgrep -f "gpu_reproduce_chain" >/dev/null && [ $(( $(date +%s) - t0 )) -lt "$WAIT" ]; do
  sleep 10
  [ $(( ($(date +%s) - t0) % 60 )) -lt 10 ] && snapshot
done
snapshot
kill $SMI 2>/dev/null
grep -v -i warp "$LOG" | tail -40
pgrep -f "gpu_reproduce_chain" >/dev/null && echo "still running after ${WAIT} s"
exit 0
