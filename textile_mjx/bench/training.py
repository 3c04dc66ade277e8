"""Training benchmark: wall-clock (compile included), env steps/s and held-out success.

Each row is one full run of :func:`textile_mjx.train.run` (all seeds in one program) with the
overrides listed in its row: on the CPU the experiments' defaults (what ``make train`` runs), on
a GPU larger batches. Env steps/s is measured during training (first logged update excluded,
so compile is not in it); ``wall s`` includes compile. Success is the deterministic policy's on
the held-out spool positions (collision-free by construction: a collision ends the episode).

The runs can be chosen with ``TEXTILE_TRAIN_BENCH``: ``;``-separated
``exp[:key=value key=value ...]`` items, e.g. ``em_ppo:agent.num_envs=1024 run.seeds=3;em_sac``.
The run folders go to a temporary directory, or to ``TEXTILE_TRAIN_BENCH_RUNS`` when it is set.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from textile_mjx.bench import Section, register

#: Larger batches for an accelerator (the CPU defaults are in experiments/*.toml).
GPU_RUNS = {
    "em_ppo": {"agent.num_envs": 2048, "agent.unroll_length": 32, "agent.batch_size": 4096,
               "agent.num_epochs": 4, "run.total_steps": 60_000_000, "run.eval_every": 25,
               "run.checkpoint_every": 100, "run.seeds": 1, "run.time_limit_s": 170},
    "em_sac": {"agent.num_envs": 256, "agent.grad_updates_per_step": 32,
               "agent.batch_size": 1024, "agent.min_replay_size": 8192,
               "agent.updates_per_call": 20, "run.total_steps": 3_000_000,
               "run.eval_every": 25, "run.checkpoint_every": 100, "run.seeds": 1,
               "run.time_limit_s": 170},
}
CPU_RUNS = {"em_sac": {}, "em_ppo": {}}


def parse_runs(text: str) -> list[tuple[str, dict]]:
    """``"em_ppo:agent.num_envs=1024 run.seeds=2;em_sac"`` -> ``[("em_ppo", {...}), ...]``.

    Runs are separated by ``;``, overrides by whitespace (values may not contain spaces).
    """
    from textile_mjx import experiments

    runs = []
    for item in filter(None, (part.strip() for part in text.split(";"))):
        name, _, rest = item.partition(":")
        runs.append((name.strip(), experiments.parse_overrides(rest.split())))
    return runs


def _row(name: str, overrides: dict, runs_dir: Path) -> list[str]:
    from textile_mjx import experiments, train

    exp = experiments.load(name, overrides)
    result = train.run(exp, runs_dir=runs_dir, progress=False, log=lambda *_: None)
    rows = [json.loads(ln) for ln in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-1]
    steps = (last["env_steps"] - first["env_steps"]) * exp.run.seeds
    rate = steps / max(last["wall_s"] - first["wall_s"], 1e-9)
    ev = result.final_eval
    succ = " ".join(f"{s:.2f}" for s in ev.get("success", []))
    reached = []
    for i in range(exp.run.seeds):
        hit = next((r for r in rows
                    if "eval/success_per_seed" in r and r["eval/success_per_seed"][i] >= 0.9), None)
        reached.append(f"{hit['env_steps']:,} ({hit['wall_s']:.0f} s)" if hit else "-")
    shown = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "experiment defaults"
    return [name, str(exp.run.seeds), f"{result.env_steps:,}", f"{result.wall_s:.0f}",
            f"{first['wall_s']:.0f}", f"{rate:,.0f}", succ or "-",
            f"{np.mean(ev['collision']):.2f}" if ev else "-",
            " ".join(reached), shown]


@register("training")
def training_bench(quick: bool = False) -> Section:
    import jax

    on_cpu = jax.devices()[0].platform == "cpu"
    spec = os.environ.get("TEXTILE_TRAIN_BENCH")
    runs = parse_runs(spec) if spec else list((CPU_RUNS if on_cpu else GPU_RUNS).items())
    if quick:
        runs = [(k, {**v, "run.total_steps": 20_000}) for k, v in runs]
    rows = []
    keep = os.environ.get("TEXTILE_TRAIN_BENCH_RUNS")  # keep the run folders there
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in runs:
            rows.append(_row(name, overrides, Path(keep or tmp)))
            print(" | ".join(rows[-1]), flush=True)
    header = ["experiment", "seeds", "env steps/seed", "wall s", "first update s",
              "env steps/s (all seeds)", "held-out success per seed", "collision",
              "env steps (wall s) to 90% eval success per seed (-: not reached)", "overrides"]
    notes = ["wall s includes compile (first update s: compile + one update); env steps/s "
             "counts all seeds, measured after the first update; success: deterministic "
             "policy, held-out spool positions (run.eval_episodes), at the end of training."]
    return Section(f"Training ({jax.devices()[0].device_kind})", header, rows, notes)
