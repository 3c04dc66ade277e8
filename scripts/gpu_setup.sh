# Sourced by the GPU scripts (scripts/gpu_cold_start.sh, scripts/gpu_layouts.sh): on a machine
# that has jax with CUDA but no package index, install the other dependencies from the wheels
# of `make wheels` (.whl/) into $SITE (default /tmp/textile-site; a warm machine keeps it), put
# them and this checkout on PYTHONPATH, make $OUT, and print the card and jax's devices.
OUT=${OUT:-gpu-out}; mkdir -p "$OUT"
SITE=${SITE:-/tmp/textile-site}
[ -d "$SITE/mujoco/mjx" ] || python3 -m pip install -q --no-index --no-deps --target "$SITE" \
  .whl/*.whl 2>&1 | grep -v WARNING
export PYTHONPATH="$SITE:$PWD" XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
python3 -c 'import jax; print(jax.devices(), "jax", jax.__version__)' || exit 1
