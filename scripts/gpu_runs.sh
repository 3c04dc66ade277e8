#!/usr/bin/env bash
# The GPU figures of BENCHMARKS.md on a machine that has jax with CUDA (Python 3.12) but no
# package index: the other dependencies install from the wheels of `make wheels` (.whl/).
#
#   bash scripts/gpu_runs.sh RUN ...     RUN = EXP:SEEDS[:key=value,key=value,...]
#
# Environment: OUT (results folder, default ./gpu-out), PHYS (seconds for the physics-mode env
# rows at batch 4096 and 16384; 0 skips them), PROFILE (seconds for scripts/gpu_profile.py,
# after the training runs; 0 skips it; PROFILE_ARGS its arguments), LIMIT (run.time_limit_s of every training run).
# The runs train side by side on the one card, each `textile_mjx train EXP --seeds SEEDS`;
# every 30 s the run folders (without their checkpoints) and each run's log ($RUNS/_logs/) are
# copied to $OUT/runs.tgz, so a call that is cut short keeps what it had. At the end:
# $OUT/BENCHMARKS.md holds the `bench.training` table of the runs. $OUT stays under 8 files.
set -u
# (RUNS_DIR: where the runs go; by default a new folder per call, so a second call on a warm
# machine trains afresh instead of finding the last call's finished runs)
OUT=${OUT:-gpu-out}; PHYS=${PHYS:-0}; LIMIT=${LIMIT:-270}; RUNS=${RUNS_DIR:-runs/gpu-$(date -u +%Y%m%d-%H%M%S)}
LOGS="$RUNS/_logs"
mkdir -p "$OUT" "$LOGS"
SITE=${SITE:-/tmp/textile-site}
# (a warm machine keeps the last call's install)
[ -n "${NO_INSTALL:-}" ] || [ -d "$SITE/mujoco/mjx" ] || python3 -m pip install -q --no-index --no-deps --target "$SITE" .whl/*.whl 2>&1 | grep -v WARNING
export PYTHONPATH="$SITE:$PWD" XLA_PYTHON_CLIENT_PREALLOCATE=false
python3 -c 'import jax, mujoco, brax, flax, optax, orbax.checkpoint; print(jax.devices(), "jax", jax.__version__, "mujoco", mujoco.__version__, "flax", flax.__version__, "optax", optax.__version__)' || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null

if [ "$PHYS" -gt 0 ]; then
  timeout "$PHYS" python3 scripts/physics_rows.py 4096 16384 2>&1 | grep -v -i warp | tee "$OUT/physics_rows.txt"
fi

snapshot() {
  tar czf "$OUT/.runs.tgz" --exclude=checkpoints "$RUNS" 2>/dev/null && mv "$OUT/.runs.tgz" "$OUT/runs.tgz"
}
( while sleep 30; do snapshot; done ) &
SNAP=$!

pids=()
declare -A seen=()  # an experiment given twice trains into gpu, gpu-2, ... (its own log each)
for spec in "$@"; do
  IFS=: read -r exp seeds extra <<<"$spec"
  seen[$exp]=$(( ${seen[$exp]:-0} + 1 ))
  id=gpu; log=$exp; [ "${seen[$exp]}" -gt 1 ] && id=gpu-${seen[$exp]} && log=$exp-${seen[$exp]}
  sets=(--set "run.time_limit_s=$LIMIT")
  if [ -n "${extra:-}" ]; then
    IFS=, read -r -a kvs <<<"$extra"
    for kv in "${kvs[@]}"; do sets+=(--set "$kv"); done
  fi
  echo "start $(date -u +%T) $exp seeds=$seeds ${sets[*]}"
  python3 -m textile_mjx train "$exp" --seeds "$seeds" --runs-dir "$RUNS" --run-id "$id" \
    --no-progress "${sets[@]}" >"$LOGS/$log.log" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; echo "run $p exit $?"; done
kill "$SNAP" 2>/dev/null
snapshot
du -sh "$RUNS"/*/gpu* 2>/dev/null
for f in "$LOGS"/*.log; do echo "== $f"; grep -v -i warp "$f" | tail -6; done
if [ $# -gt 1 ]; then
  note="$# runs trained side by side on the one card (textile_mjx train EXP --seeds N, the seeds vmapped in one program per run, run.time_limit_s=$LIMIT), so the wall-clock and env steps/s of each are those of a shared GPU."
else
  note="one run alone on the card (textile_mjx train EXP --seeds N, the seeds vmapped in one program, run.time_limit_s=$LIMIT)."
fi
ls -d "$RUNS"/*/gpu* >/dev/null 2>&1 && python3 -m textile_mjx.bench.training "$RUNS"/*/gpu* \
  --out "$OUT/BENCHMARKS.md" --note "$note"

# the profile runs last, alone on the card (a call cut short loses it first)
if [ "${PROFILE:-0}" -gt 0 ]; then
  timeout "$PROFILE" python3 scripts/gpu_profile.py --out /tmp/profile ${PROFILE_ARGS:-} 2>&1 \
    | grep -v -i warp | tee "$OUT/profile.txt"
  cp /tmp/profile/profile.json /tmp/profile/hlo.tgz /tmp/profile/trace.tgz "$OUT/" 2>/dev/null
fi
