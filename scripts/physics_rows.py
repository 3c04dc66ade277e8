"""Physics-mode rows of the environment benchmark at the given batches, as markdown table rows.

``python scripts/physics_rows.py 4096 16384``: the rows ``python -m textile_mjx.bench --only env``
writes for physics mode, for these batches only (the full benchmark reaches them last).
"""

import sys

import jax

from textile_mjx import envs
from textile_mjx.bench import time_compiled
from textile_mjx.bench.env import _actions, _row, _states

print(f"device: {jax.devices()[0].device_kind}; jax {jax.__version__}", flush=True)
env = envs.make("reach_ea", mode="physics")
for n in map(int, sys.argv[1:]):
    states, actions = _states(env, n), _actions(n)
    row = _row("physics", "step", n, *time_compiled(jax.vmap(env.step), (states, actions), 5))
    print("| " + " | ".join(row) + " |", flush=True)
