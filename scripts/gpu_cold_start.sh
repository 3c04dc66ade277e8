#!/usr/bin/env bash
# The cold-start figures of BENCHMARKS.md ("Cold start") on a machine that has jax with CUDA but
# no package index (the other dependencies install from the wheels of `make wheels`, .whl/):
#
#   OUT=dir BEFORE=<checkout> bash scripts/gpu_cold_start.sh
#
# 1. the compile profile (`python -m textile_mjx.bench --only compile`) of the experiments in
#    COMPILE_EXPS (default em_sac), side by side with the checkout BEFORE (optional) in one run,
#    then of AFTER_ONLY_EXPS (default em_ppo,em_td3) for this checkout alone;
# 2. `python -m textile_mjx train em_sac --seeds 1` twice with a new, empty compile cache
#    (cold, then warm): the wall-clock of each process and of its first row at >= 95%
#    held-out success.
# Everything goes to $OUT (BENCHMARKS.md blocks, logs, metrics). COMPILE=0 skips step 1;
# TRAIN_ARGS are added to step 2's command (e.g. a shorter --steps).
set -u
# shellcheck source=scripts/gpu_setup.sh
source "$(dirname "$0")/gpu_setup.sh"

if [ "${COMPILE:-1}" = 1 ]; then  # COMPILE=0: the training runs only
TEXTILE_COMPILE_BENCH_EXPERIMENTS=${COMPILE_EXPS:-em_sac} \
  TEXTILE_COMPILE_BENCH_BEFORE=${BEFORE:-} \
  python3 -m textile_mjx.bench --only compile --out "$OUT/BENCHMARKS.md" 2>&1 \
  | grep -v -i warp | tee "$OUT/compile.txt"
fi
if [ "${COMPILE:-1}" = 1 ] && [ -n "${AFTER_ONLY_EXPS-em_ppo,em_td3}" ]; then
  TEXTILE_COMPILE_BENCH_EXPERIMENTS=${AFTER_ONLY_EXPS:-em_ppo,em_td3} \
    python3 -m textile_mjx.bench --only compile --out "$OUT/BENCHMARKS-after.md" 2>&1 \
    | grep -v -i warp | tee -a "$OUT/compile.txt"
fi

export XDG_CACHE_HOME=$(mktemp -d) JAX_COMPILATION_CACHE_DIR=
for run in cold warm; do
  start=$(date +%s.%N)
  python3 -m textile_mjx train em_sac --seeds 1 --runs-dir "$OUT/runs" --run-id "$run" \
    --no-progress --set run.keep_best=false ${TRAIN_ARGS:-} > "$OUT/train_$run.log" 2>&1
  end=$(date +%s.%N)
  python3 - "$OUT/runs/em_sac/$run/metrics.jsonl" "$start" "$end" "$run" <<'PY' | tee -a "$OUT/cold_start.txt"
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
start, end, run = float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
# before the run's clock started: imports and the env build; after its last row: the policy's
# save and the exit. Both are counted as before the run (so the times below are upper bounds).
offset = (end - start) - rows[-1]["wall_s"]
hit = next((r for r in rows if r.get("eval/success", 0) >= 0.95), None)
print(f"em_sac {run}: process {end - start:.1f} s; first update {offset + rows[0]['wall_s']:.1f}"
      f" s after the process started; >= 95% held-out: " + (
          f"{hit['eval/success']:.2f} at update {hit['update']} ({hit['env_steps']:,} env "
          f"steps), {offset + hit['wall_s']:.1f} s after the process started" if hit
          else "not reached"))
PY
  grep -v -i warp "$OUT/train_$run.log" | head -2
  grep -v -i warp "$OUT/train_$run.log" | tail -5
done
