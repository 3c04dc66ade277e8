"""K-FAC's inverse refresh: eigendecompositions against Cholesky inverses, and em_td3's update.

Part 1, in this process: for layers of the paper profile's networks (factors ``A`` of
``d_in + 1`` and ``G`` of ``d_out`` rows), batched over seeds (``vmap``, as a trainer runs
them), the refresh of ``damping_type='pi'`` as it was (``jnp.linalg.eigh`` of ``A`` and ``G``,
what ``'exact'`` still does) and as it is (π from the traces and the two damped inverses by
Cholesky), and the per-update step of each (``Q (Qᵀ W Q / D) Qᵀ`` against ``Ainv W Ginv``), on
the same random SPD factors; median of repeats after a warm-up.

Part 2, one fresh process per source tree: em_td3 under the paper profile (``run.seeds``
seeds vmapped in one program, ``agent.updates_per_call`` iterations of 16 env steps and 16
gradient steps per call), seconds per compiled ``update`` call (median, after the calls that
fill the replay buffer past ``min_replay_size`` and compile), for this tree and, given
(``--old-tree DIR`` or ``TEXTILE_KFAC_BENCH_OLD``), a checkout of another commit, the trees
in turn for ``--rounds`` rounds.

Run: ``python -m textile_mjx.bench.kfac [--old-tree DIR] [--seeds 10] [--calls 5]`` (prints
the tables), or ``python -m textile_mjx.bench --only kfac`` (opt-in; the old tree from the
environment variable). Results: ``docs/notes/kfac-inverses.md``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from textile_mjx.bench import Section, register

#: (d_in + 1, d_out) of the layers timed: SAC's [256, 256] hidden layer, TD3's [400, 300]
LAYERS = ((257, 256), (401, 300))
DAMPING = 0.01  # the em_* experiments' K-FAC damping

_PROBE = r"""
import json, statistics, sys, time
import jax
from textile_mjx import agents, profiles
seeds, upc, calls = (int(a) for a in sys.argv[1:4])
exp = profiles.load("em_td3", "paper", {"agent.updates_per_call": upc})
env = exp.make_env()
trainer = agents.make_trainer(exp.algorithm, env, exp.agent)
init = jax.jit(jax.vmap(trainer.init))
update = jax.jit(jax.vmap(trainer.update), donate_argnums=0)
state = jax.block_until_ready(init(jax.random.split(jax.random.PRNGKey(0), seeds)))
t0 = time.perf_counter()
state, _ = jax.block_until_ready(update(state))  # compiles
first = time.perf_counter() - t0
warm = -(-exp.agent.min_replay_size // (upc * exp.agent.num_envs))  # calls before training
for _ in range(warm):
    state, _ = jax.block_until_ready(update(state))
times = []
for _ in range(calls):
    t0 = time.perf_counter()
    state, _ = jax.block_until_ready(update(state))
    times.append(time.perf_counter() - t0)
print(json.dumps({"first_s": first, "times": times, "env_steps_per_call": upc * exp.agent.num_envs,
                  "jax": jax.__version__, "kfac": exp.agent.kfac,
                  "hidden": list(exp.agent.hidden_sizes), "batch": exp.agent.batch_size}))
"""


def median_time(fn, args, repeats: int) -> float:
    """Median seconds per call of a compiled ``fn(*args)``, after two warm-up calls."""
    import jax

    for _ in range(2):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _factors(seeds: int, d_a: int, d_g: int):
    """Random SPD factors ``{('l',): {'A', 'G'}}`` and gradients, batched over seeds."""
    import jax
    import jax.numpy as jnp

    ka, kg, kw = jax.random.split(jax.random.PRNGKey(d_a * 1000 + d_g), 3)
    xa = jax.nn.relu(jax.random.normal(ka, (seeds, 4 * d_a, d_a)))
    xg = 0.1 * jax.random.normal(kg, (seeds, 4 * d_g, d_g))
    a = jnp.einsum("sni,snj->sij", xa, xa) / xa.shape[1]
    g = jnp.einsum("sni,snj->sij", xg, xg) / xg.shape[1]
    return {("l",): {"A": a, "G": g}}, jax.random.normal(kw, (seeds, d_a, d_g))


def _old_pi_step(w, e, damping):
    """The step of ``damping_type='pi'`` from the eigendecompositions (before the change)."""
    import jax.numpy as jnp

    s_a, q_a, s_g, q_g = e["sA"], e["QA"], e["sG"], e["QG"]
    t_a, t_g = jnp.mean(s_a), jnp.mean(s_g)
    ok = (t_a > 0) & (t_g > 0)
    pi = jnp.clip(jnp.sqrt(jnp.where(ok, t_a, 1.0) / jnp.where(ok, t_g, 1.0)), 1e-6, 1e6)
    gamma = jnp.sqrt(damping)
    denom = jnp.outer(s_a + pi * gamma, s_g + gamma / pi)
    return q_a @ ((q_a.T @ w @ q_g) / denom) @ q_g.T


def refresh_rows(seeds: int, repeats: int) -> list[list[str]]:
    """Part 1: ms per batched refresh and per batched step, before and after, per layer."""
    import jax
    import jax.numpy as jnp

    from textile_mjx.batching import cond_any
    from textile_mjx.optim._eigen import _eigen_of
    from textile_mjx.optim._inverse import _pi_inverses_of

    old, new = cond_any(_eigen_of), cond_any(functools.partial(_pi_inverses_of,
                                                               damping=DAMPING))
    flags = jnp.ones((seeds,), bool)
    rows = []
    for d_a, d_g in LAYERS:
        factors, w = _factors(seeds, d_a, d_g)
        stale_old = jax.tree.map(jnp.zeros_like, jax.vmap(_eigen_of)(factors))
        stale_new = jax.tree.map(jnp.zeros_like, factors)
        stale_new = {("l",): {"Ainv": stale_new[("l",)]["A"], "Ginv": stale_new[("l",)]["G"]}}
        f_old = jax.jit(jax.vmap(lambda f, s, st: old(f, (s,), st)))
        f_new = jax.jit(jax.vmap(lambda f, s, st: new(f, (s,), st)))
        t_old = median_time(f_old, (flags, factors, stale_old), repeats)
        t_new = median_time(f_new, (flags, factors, stale_new), repeats)
        e, inv = f_old(flags, factors, stale_old), f_new(flags, factors, stale_new)
        s_old = jax.jit(jax.vmap(lambda w, e: _old_pi_step(w, e[("l",)], DAMPING)))
        s_new = jax.jit(jax.vmap(lambda w, i: i[("l",)]["Ainv"] @ w @ i[("l",)]["Ginv"]))
        p_old, p_new = median_time(s_old, (w, e), repeats), median_time(s_new, (w, inv), repeats)
        diff = jnp.linalg.norm(s_old(w, e) - s_new(w, inv)) / jnp.linalg.norm(s_old(w, e))
        rows.append([f"{d_a} x {d_a}, {d_g} x {d_g}", str(seeds), f"{1e3 * t_old:.1f}",
                     f"{1e3 * t_new:.1f}", f"{t_old / t_new:.1f}x", f"{1e3 * p_old:.2f}",
                     f"{1e3 * p_new:.2f}", f"{float(diff):.1e}"])
        print(" | ".join(rows[-1]), flush=True)
    return rows


def update_probe(tree: Path, seeds: int, updates_per_call: int, calls: int) -> dict:
    """Part 2: em_td3's update timed in a fresh process importing ``textile_mjx`` from
    ``tree`` (a source checkout: ``textile_mjx/``, ``experiments/``, ``mjcf/``)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", _PROBE, str(seeds), str(updates_per_call),
                          str(calls)], cwd=tree, env=env, capture_output=True, text=True,
                         check=False)
    if out.returncode:
        raise RuntimeError(f"probe in {tree} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def section(old_tree: str | None, seeds: int = 10, calls: int = 5, repeats: int = 10,
            updates_per_call: int = 5, rounds: int = 2) -> Section:
    """Both parts as one :class:`Section` (the em_td3 rows in the notes)."""
    import jax

    rows = refresh_rows(seeds, repeats)
    notes = [
        f"refresh ms: one batched refresh of the layer's two factors over {seeds} seeds "
        "(vmapped, every member due), median of "
        f"{repeats}; eigh: `jnp.linalg.eigh` of A and G (the 'pi' refresh before, 'exact' "
        f"now); Cholesky: π and the damped inverses (the 'pi' refresh now); damping {DAMPING}.",
        "step ms: one batched preconditioned step of that layer, `Q (QᵀWQ / D) Qᵀ` (before) "
        "against `Ainv W Ginv` (now); rel. diff: of the two steps, float32.",
    ]
    trees = [("this tree", Path(__file__).resolve().parents[2])]
    if old_tree:
        trees.insert(0, ("old tree", Path(old_tree)))
    for round_ in range(rounds):  # the trees in turn, so that a change of load hits both
        for label, tree in trees:
            r = update_probe(tree, seeds, updates_per_call, calls)
            t = statistics.median(r["times"])
            notes.append(
                f"em_td3 update, round {round_ + 1}, {label} ({tree}): {t:.2f} s per call "
                f"(median of {calls}: " + ", ".join(f"{x:.2f}" for x in r["times"])
                + f"), {r['env_steps_per_call']} env steps per seed per call = "
                f"{r['env_steps_per_call'] / t:.1f} env steps/s per seed, {seeds} seeds; first "
                f"call (compile) {r['first_s']:.1f} s; hidden {r['hidden']}, batch "
                f"{r['batch']}, kfac {r['kfac']}")
            print(notes[-1], flush=True)
    header = ["layer A, G", "seeds", "eigh refresh ms", "Cholesky refresh ms", "speed-up",
              "step ms (eigen)", "step ms (inverses)", "rel. diff"]
    return Section(f"K-FAC inverse refresh ({jax.devices()[0].device_kind})", header, rows, notes)


@register("kfac")
def kfac_bench(quick: bool = False) -> Section:
    """Opt-in (``--only kfac``); the old tree from ``TEXTILE_KFAC_BENCH_OLD``."""
    return section(os.environ.get("TEXTILE_KFAC_BENCH_OLD"), seeds=10,
                   calls=2 if quick else 5, repeats=3 if quick else 10,
                   rounds=1 if quick else 2)


def main(argv: list[str] | None = None) -> int:
    from textile_mjx import bench

    parser = argparse.ArgumentParser(prog="python -m textile_mjx.bench.kfac",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--old-tree", default=os.environ.get("TEXTILE_KFAC_BENCH_OLD"),
                        help="a source checkout of another commit, timed beside this one")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--calls", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--updates-per-call", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=2, help="em_td3 probes per tree, in turn")
    args = parser.parse_args(argv)
    print(bench.render(section(args.old_tree, args.seeds, args.calls, args.repeats,
                               args.updates_per_call, args.rounds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
