"""Compile profile: per compiled program of a run's first update, trace, lower and compile
time and the program's size, cold (empty compile cache) and warm (the same command again).

Each measurement is a fresh process (``python -m textile_mjx.bench.compile probe EXP``) that
trains ``EXP`` for one update and one held-out evaluation (``train.run``, one seed, the
experiment file's settings) and records JAX's monitoring events per program: Python tracing
(``jaxpr_trace``), lowering to StableHLO (``jaxpr_to_mlir_module``) and the backend compile
(``backend_compile``: XLA's compile, or the load of a cached executable). The two processes
of an experiment share a new compile cache folder; the second finds what the first wrote.
Size: the StableHLO text of ``init``, ``update`` and the evaluator, lowered again after the
run (operations = lines).

Example (the opt-in ``compile`` section of ``python -m textile_mjx.bench --only compile``)::

    python -m textile_mjx.bench.compile probe em_sac   # one JSON line: programs, times
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from textile_mjx.bench import Section, register

EXPERIMENTS = ("em_sac", "em_ppo", "em_td3")
HEADER = ["experiment", "cache", "first update s", "programs (compiled / loaded)", "program",
          "trace s", "lower s", "compile s", "StableHLO ops"]
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
           "/jax/core/compile/backend_compile_duration": "compile"}
_COUNTED = {"/jax/compilation_cache/compile_requests_use_cache": "requests",
            "/jax/compilation_cache/cache_hits": "hits"}
_MAIN = ("init", "update", "eval_one")  # the programs a run is made of; the rest are small


def _record():
    """Start recording the compile events; returns the per-program times and the counts of
    programs looked up in and loaded from the compile cache that it fills."""
    import jax

    times: dict = collections.defaultdict(lambda: dict.fromkeys(_EVENTS.values(), 0.0))
    counts = {"requests": 0, "hits": 0}

    def listen(event, seconds, fun_name="?", **_):
        if event in _EVENTS:
            name = fun_name[4:-1] if fun_name.startswith("jit(") else fun_name
            times[name][_EVENTS[event]] += seconds

    def count(event, **_):
        if event in _COUNTED:
            counts[_COUNTED[event]] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    jax.monitoring.register_event_listener(count)
    return times, counts


def _sizes(built, exp, state) -> dict:
    """StableHLO operations (text lines) of the run's three main programs."""
    import jax

    keys = jax.random.split(jax.random.PRNGKey(0), exp.run.seeds)
    params = built.trainer.policy_params(state)
    from textile_mjx.agents import evaluation

    evaluate = built.evaluator(exp)
    try:  # evaluate(params, keys, targets)
        targets = evaluation.held_out_targets(built.env, exp.run.eval_episodes)
        lowered_eval = evaluate.lower(params, keys, targets)
    except TypeError:  # a checkout from before the targets were an argument
        lowered_eval = evaluate.lower(params, keys)
    lowered = {"init": jax.jit(jax.vmap(built.trainer.init)).lower(keys),
               "update": jax.jit(jax.vmap(built.trainer.update)).lower(state),
               "eval_one": lowered_eval}
    return {k: v.as_text().count("\n") for k, v in lowered.items()}


def probe(name: str) -> dict:
    """One process: one update and one evaluation of ``name``; its compile record. (Also runs
    on a checkout without :mod:`textile_mjx.compile_cache`: JAX's own variables then set the
    cache.)"""
    t0 = time.time()
    from textile_mjx import experiments, train

    try:
        from textile_mjx.compile_cache import enable_compile_cache
    except ImportError:  # a checkout from before the cache was on by default
        enable_compile_cache = None
    if enable_compile_cache is not None:
        enable_compile_cache()
    times, counts = _record()
    exp = experiments.load(name, {"run.seeds": 1})
    from textile_mjx.programs import built as _built

    per_update = _built(exp, 1).trainer.env_steps_per_update
    exp = experiments.load(name, {"run.seeds": 1, "run.total_steps": per_update})
    with tempfile.TemporaryDirectory() as runs:
        result = train.run(exp, runs_dir=runs, progress=False, log=lambda *_: None)
    first = time.time() - t0
    seen, hits = {k: dict(v) for k, v in times.items()}, counts["hits"]
    compiled = counts["requests"] - hits if counts["requests"] else len(seen)
    sizes = _sizes(_built(exp, 1), exp, result.state)  # (traces again: after the snapshot)
    import textile_mjx

    return {"experiment": name, "first_update_s": first, "hits": hits, "compiled": compiled,
            "programs": seen, "ops": sizes, "package": str(Path(textile_mjx.__file__).parent)}


def _run_probe(name: str, cache: str, checkout: str | None = None) -> dict:
    """:func:`probe` in a new process, on this package or on the one in ``checkout``."""
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": cache,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.2"}  # the same for both
    if checkout:
        checkout = os.path.abspath(checkout)
        env["PYTHONPATH"] = os.pathsep.join([checkout, env.get("PYTHONPATH", "")])
    load = ("import importlib.util as u, sys; s = u.spec_from_file_location('probe', sys.argv[1]);"
            " m = u.module_from_spec(s); s.loader.exec_module(m); sys.exit(m.main(sys.argv[2:]))")
    out = subprocess.run([sys.executable, "-c", load, __file__, "probe", name],
                         capture_output=True, text=True, env=env, check=True,
                         cwd=checkout or os.getcwd())
    return json.loads(out.stdout.strip().splitlines()[-1])


def rows_of(rec: dict, label: str) -> list[list[str]]:
    """The table rows of one probe: the main programs, then the rest summed."""
    progs = rec["programs"]
    rest = [p for p in progs if p not in _MAIN]
    head = [rec["experiment"], label, f"{rec['first_update_s']:.1f}",
            f"{rec['compiled']} / {rec['hits']}"]
    rows = []
    for name in [*[p for p in _MAIN if p in progs], "other"]:
        t = progs[name] if name != "other" else {
            k: sum(progs[p][k] for p in rest) for k in _EVENTS.values()}
        ops = str(rec["ops"].get(name, "")) if name != "other" else f"({len(rest)} programs)"
        rows.append((head if not rows else [""] * 4) + [
            name, f"{t['trace']:.2f}", f"{t['lower']:.2f}", f"{t['compile']:.2f}", ops])
    return rows


@register("compile")
def compile_bench(quick: bool = False) -> Section:
    """Cold and warm first update of em_sac, em_ppo and em_td3 (or the comma-separated
    ``TEXTILE_COMPILE_BENCH_EXPERIMENTS``), per program; with
    ``TEXTILE_COMPILE_BENCH_BEFORE=<checkout>`` the same of that checkout, in the same run."""
    before = os.environ.get("TEXTILE_COMPILE_BENCH_BEFORE")
    chosen = os.environ.get("TEXTILE_COMPILE_BENCH_EXPERIMENTS")
    names = chosen.split(",") if chosen else EXPERIMENTS[:1] if quick else EXPERIMENTS
    rows = []
    for name in names:
        for tag, checkout in ([("before", before)] if before else []) + [("", None)]:
            with tempfile.TemporaryDirectory() as cache:
                for label in ("cold", "warm"):
                    rec = _run_probe(name, cache, checkout)
                    rows += rows_of(rec, f"{tag} {label}".strip())
                    print(" | ".join(rows[-1]), flush=True)
    return Section("Compile profile (first update: compile + one update + one evaluation)",
                   HEADER, rows, [
                       "Each row set is one fresh process (`python -m textile_mjx.bench."
                       "compile probe EXP`, one seed, the experiment file's settings); warm = "
                       "the same command again with the first's compile cache (a new folder "
                       "per experiment; programs under 0.2 s of compile are not written). "
                       "compile s of a warm program is the load of its cached executable. "
                       "programs: compiled / loaded from the cache. StableHLO ops: lines of the "
                       "lowered program. before: the checkout named by "
                       "TEXTILE_COMPILE_BENCH_BEFORE, in the same run."])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] != "probe":
        print("usage: python -m textile_mjx.bench.compile probe EXP", file=sys.stderr)
        return 2
    print(json.dumps(probe(argv[1])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
