"""Where a run's first update spends its time, phase by phase (the BENCHMARKS "Cold start" note).

    python scripts/warm_phases.py [EXP]     # default em_sac; one seed, the file's settings

Prints the seconds of: the imports, the env and trainer build, ``init``, the first ``update``,
one held-out evaluation, one checkpoint and the policy's save, each blocked until done; run it
after a run of the same experiment to see a warm start (the compile cache filled), or with
``TEXTILE_MJX_COMPILE_CACHE=0`` for a cold one.
"""

import sys
import time

t0 = time.perf_counter()
import jax  # noqa: E402

from textile_mjx import compile_cache, experiments, programs, train  # noqa: E402
from textile_mjx.agents import evaluation  # noqa: E402


def main(name: str) -> None:
    marks = [("imports", time.perf_counter())]
    compile_cache.enable_compile_cache()
    exp = experiments.load(name, {"run.seeds": 1})
    built = programs.built(exp, 1)
    marks.append(("env + trainer build", time.perf_counter()))
    keys = jax.random.split(jax.random.PRNGKey(exp.run.seed), 1)
    state = jax.block_until_ready(built.init(keys))
    marks.append(("init", time.perf_counter()))
    state, metrics = jax.block_until_ready(built.update(state))
    marks.append(("first update", time.perf_counter()))
    params = built.trainer.policy_params(state)
    targets = evaluation.held_out_targets(built.env, exp.run.eval_episodes)
    jax.block_until_ready(built.evaluator(exp)(params, keys, targets))
    marks.append((f"evaluation ({exp.run.eval_episodes} spools)", time.perf_counter()))
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        manager = train._checkpointer(Path(tmp))
        train._save(manager, 1, state)
        marks.append(("checkpoint", time.perf_counter()))
        train.save_policy(Path(tmp) / "policy", exp, params)
        marks.append(("policy save", time.perf_counter()))
    last = t0
    for label, t in marks:
        print(f"{label}: {t - last:.2f} s")
        last = t
    print(f"total: {last - t0:.2f} s; compile cache: {compile_cache.stats()}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "em_sac")
