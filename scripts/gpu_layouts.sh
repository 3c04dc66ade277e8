#!/usr/bin/env bash
# The layout experiments' GPU figures (BENCHMARKS.md "Layouts", docs/report-layouts/) on a
# machine that has jax with CUDA but no package index (the other dependencies install from the
# wheels of `make wheels`, .whl/). Two stages, each fits one call of a 10-minute machine:
#
#   STAGE=train OUT=dir bash scripts/gpu_layouts.sh
#       `textile_mjx train EXP --seeds $SEEDS --profile gpu` for every experiment of EXPS
#       (default layout_em_sac,layout_em_ppo) side by side on the one card, an empty compile
#       cache, NVIDIA's Multi-Process Service on when the machine has it; EXTRA adds runs of
#       other settings beside them ("EXP|RUN_ID|--set k=v ...", several separated by ";").
#       EVAL=1 then evaluates every run (as the second stage does, the runs side by side).
#       The runs (without their checkpoints) and the logs go to $OUT/runs.tgz, refreshed every
#       30 s, so a call cut short keeps what it had.
#   STAGE=plan RUNS=dir OUT=dir bash scripts/gpu_layouts.sh
#       on the runs of the first stage (unpacked under RUNS): `textile_mjx eval RUN --episodes
#       100` of each (native replay on every core) -> $OUT/runs.tgz; `textile_mjx baselines
#       --experiment layout_em_sac --policies $POLICIES` (default RUNS/*/gpu, one run per
#       experiment) on the same 100 held-out (spool,
#       layout) queries, the machine otherwise idle -> $OUT/layout_baselines.json; then each
#       policy's time per query at batches of BATCHES (default 100,1000,10000) ->
#       $OUT/batches.json.
set -u
# shellcheck source=scripts/gpu_setup.sh
source "$(dirname "$0")/gpu_setup.sh"
date -u +"start %F %T UTC"

if [ "${STAGE:-train}" = train ]; then
  RUNS=${RUNS:-runs/layouts-$(date -u +%Y%m%d-%H%M%S)}; mkdir -p "$RUNS/_logs"
  export JAX_COMPILATION_CACHE_DIR=/tmp/layouts-cache-$$  # empty: the cold start counts
  snapshot() { tar czf "$OUT/.runs.tgz" --exclude=checkpoints "$RUNS" 2>/dev/null \
                 && mv "$OUT/.runs.tgz" "$OUT/runs.tgz"; }
  ( while sleep 30; do snapshot; done ) &
  SNAP=$!
  command -v nvidia-cuda-mps-control >/dev/null && nvidia-cuda-mps-control -d && echo "MPS on"
  pids=() logs=()
  launch() {  # EXP RUN_ID [train arguments]
    local exp=$1 id=$2; shift 2
    echo "start $(date -u +%T) $exp $id $*"
    python3 -m textile_mjx train "$exp" --seeds "${SEEDS:-5}" --profile gpu --runs-dir "$RUNS" \
      --run-id "$id" --no-progress ${TRAIN_ARGS:-} "$@" >"$RUNS/_logs/$exp-$id.log" 2>&1 &
    pids+=($!) logs+=("$RUNS/_logs/$exp-$id.log")
  }
  IFS=, read -r -a exps <<<"${EXPS:-layout_em_sac,layout_em_ppo}"
  for exp in "${exps[@]}"; do launch "$exp" gpu; done
  IFS=';' read -r -a extra <<<"${EXTRA:-}"
  for spec in "${extra[@]}"; do
    IFS='|' read -r exp id args <<<"$spec"
    # shellcheck disable=SC2086  # the arguments split as given
    launch "$exp" "$id" $args
  done
  for p in "${pids[@]}"; do wait "$p"; echo "run $p exit $? at $(date -u +%T)"; done
  for log in "${logs[@]}"; do echo "== $log"; grep -v -i warp "$log" | tail -5; done
  if [ -n "${EVAL:-}" ]; then  # EVAL=1: the held-out evaluation of every run, side by side
    pids=()
    for run in "$RUNS"/*/gpu*; do
      python3 -m textile_mjx eval "$run" --episodes 100 >"$run/eval.log" 2>&1 &
      pids+=($!)
    done
    for p in "${pids[@]}"; do wait "$p"; done
    for run in "$RUNS"/*/gpu*; do echo "== $run"; grep -E "^  (success|collision) |native" \
      "$run/eval.log"; done
    date -u +"evaluated %T"
  fi
  kill "$SNAP" 2>/dev/null
  snapshot
  ls -la "$OUT"
else
  RUNS=${RUNS:?the unpacked runs of STAGE=train}
  for run in "$RUNS"/*/gpu*; do
    [ -f "$run/eval.json" ] || python3 -m textile_mjx eval "$run" --episodes 100 2>&1 \
      | grep -v -i warp | tee "$run/eval.log" | grep -E "success|collision|native|written"
  done
  tar czf "$OUT/runs.tgz" --exclude=checkpoints "$RUNS"
  python3 -m textile_mjx baselines --experiment layout_em_sac --episodes 100 \
    --policies ${POLICIES:-"$RUNS"/*/gpu} --out "$OUT/layout_baselines.json" 2>&1 \
    | grep -v -i warp
  # shellcheck disable=SC2086
  python3 - "$OUT/batches.json" "${BATCHES:-100,1000,10000}" ${POLICIES:-"$RUNS"/*/gpu} <<'EOF'
import json, sys
from textile_mjx.baselines import compare
out, sizes, runs = sys.argv[1], [int(b) for b in sys.argv[2].split(",")], sys.argv[3:]
res = {str(n): compare.time_policies(runs, n) for n in sizes}
for n, per in res.items():
    for exp, t in per.items():
        print(f"{exp}: batch {n}: {1e3 * t['seconds_per_query']:.4g} ms per query "
              f"(compile {t['compile_seconds']:.1f} s)")
json.dump(res, open(out, "w"), indent=1)
EOF
fi
date -u +"end %F %T UTC"
