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


def _segments(rows: list[dict]) -> list[list[dict]]:
    """The metrics rows split where ``wall_s`` restarts (a ``--resume`` starts its own clock)."""
    parts: list[list[dict]] = []
    for r in rows:
        if not parts or r["wall_s"] < parts[-1][-1]["wall_s"]:
            parts.append([])
        parts[-1].append(r)
    return parts


def overrides_of(exp: dict) -> dict:
    """What a run's ``experiment.json`` changed from its experiment file, as
    ``{"section.key": value}`` (``run.seeds`` left out: the table has a column for it); empty
    for a run that saved no configs or whose experiment file is unknown here."""
    from textile_mjx import experiments

    if "agent" not in exp or exp.get("name") not in experiments.EXPERIMENTS:
        return {}
    base = json.loads(json.dumps(experiments.load(exp["name"]).to_dict()))  # tuples -> lists
    out = {}
    for section, saved in (("agent", "agent"), ("env", "env_overrides"), ("run", "run")):
        old, new = base.get(saved, {}), exp.get(saved, {})
        for key in sorted(set(old) | set(new)):
            if (section, key) != ("run", "seeds") and old.get(key) != new.get(key):
                out[f"{section}.{key}"] = new.get(key)
    return out


def run_row(run_dir: Path | str, overrides: dict | None = None) -> list[str]:
    """One table row from a finished run folder (``experiment.json`` + ``metrics.jsonl``);
    ``overrides`` default to what the saved configs change from the experiment file.

    A resumed run counts the wall time of each of its parts (each part's clock restarts, its
    compile included); env steps/s leaves out each part's first logged update (compile). The
    steps (wall s) to 90% count the wall time of the earlier parts in.
    """
    run_dir = Path(run_dir)
    exp = json.loads((run_dir / "experiment.json").read_text())
    seeds = exp["run"]["seeds"]
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    parts = _segments(rows)
    wall = sum(part[-1]["wall_s"] for part in parts)
    timed_steps = sum(part[-1]["env_steps"] - part[0]["env_steps"] for part in parts) * seeds
    timed_s = sum(part[-1]["wall_s"] - part[0]["wall_s"] for part in parts)
    rate = timed_steps / max(timed_s, 1e-9)
    last = rows[-1]
    reached = []
    for i in range(seeds):
        offset, hit = 0.0, None
        for part in parts:
            hit = next((r for r in part if r.get("eval/success_per_seed", [0] * seeds)[i] >= 0.9),
                       None)
            if hit:
                break
            offset += part[-1]["wall_s"]
        reached.append(f"{hit['env_steps']:,} ({offset + hit['wall_s']:.0f} s)" if hit else "-")
    succ = " ".join(f"{s:.2f}" for s in last.get("eval/success_per_seed", []))
    coll = last.get("eval/collision_per_seed")
    if overrides is None:
        overrides = overrides_of(exp)
    shown = ", ".join(f"{k}={v}" for k, v in overrides.items()) or "experiment defaults"
    if len(parts) > 1:
        shown += f" ({len(parts)} parts: resumed {len(parts) - 1}x)"
    return [exp["name"], str(seeds), f"{last['env_steps']:,}", f"{wall:.0f}",
            f"{parts[0][0]['wall_s']:.0f}", f"{rate:,.0f}", succ or "-",
            f"{np.mean(coll):.2f}" if coll else "-", " ".join(reached), shown]


def _row(name: str, overrides: dict, runs_dir: Path) -> list[str]:
    from textile_mjx import experiments, train

    exp = experiments.load(name, overrides)
    result = train.run(exp, runs_dir=runs_dir, progress=False, log=lambda *_: None)
    return run_row(result.run_dir, overrides)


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
    return Section(f"Training ({jax.devices()[0].device_kind})", HEADER, rows, list(NOTES))


HEADER = ["experiment", "seeds", "env steps/seed", "wall s", "first update s",
          "env steps/s (all seeds)", "held-out success per seed", "collision",
          "env steps (wall s) to 90% eval success per seed (-: not reached)", "overrides"]
NOTES = ("wall s includes compile (first update s: compile + one update); env steps/s "
         "counts all seeds, measured after the first update; success: deterministic "
         "policy, held-out spool positions (run.eval_episodes), at the end of training.",)


def main(argv: list[str] | None = None) -> int:
    """``python -m textile_mjx.bench.training RUN_DIR ... [--out F] [--note TEXT]``: the
    training table of runs already trained (``textile_mjx train``), merged into ``--out`` under
    this machine's device kind (run it where the runs trained)."""
    import argparse

    import jax

    from textile_mjx import bench

    parser = argparse.ArgumentParser(prog="python -m textile_mjx.bench.training",
                                     description=main.__doc__)
    parser.add_argument("runs", nargs="+", help="run folders (runs/<exp>/<run-id>)")
    parser.add_argument("--out", default="BENCHMARKS.md", help="markdown file to update")
    parser.add_argument("--note", action="append", default=[], help="a note under the table")
    args = parser.parse_args(argv)
    missing = [r for r in args.runs if not (Path(r) / "metrics.jsonl").is_file()]
    if missing:
        parser.error(f"not run folders (no metrics.jsonl): {missing}")
    rows = [run_row(r) for r in args.runs]
    section = Section(f"Training ({jax.devices()[0].device_kind})", HEADER, rows,
                      [*NOTES, *args.note])
    out = Path(args.out)
    block = bench.render(section)
    out.write_text(bench.merge(out.read_text() if out.exists() else "", "training",
                               bench.device_kind(), block))
    print(block)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
