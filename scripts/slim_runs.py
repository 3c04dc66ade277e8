"""Copy the small files of reproduce runs for the trip back from a GPU machine, eval.json slimmed.

    python3 scripts/slim_runs.py SRC DST

Copies SRC's top-level files, ``runs/*.json`` and each run's ``metrics.jsonl``,
``selection.json``, ``experiment.json`` and ``policy/experiment.json`` to DST (the same relative
paths), and each run's ``eval.json`` slimmed: every seed's ``q_jitter`` and ``q_jitter_success``
(what the report derives from the joint paths, :func:`textile_mjx.report.evals.joint_jitter`)
computed from all its episodes into its metrics, then the per-step paths (``q``, ``tcp``,
``d_min``) kept for the first ``KEEP_PATHS`` episodes of each seed only (the figures' episodes
come from these), floats at 6 significant digits; ``slimmed`` in the file says so. A file whose
copy is newer than its source is skipped, so a repeated call copies only what changed.
"""

import json
import shutil
import sys
from pathlib import Path

import numpy as np

from textile_mjx.report.evals import joint_jitter

KEEP_PATHS = 20
PATHS = ("q", "tcp", "d_min")


def _round(x):
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, list):
        return [_round(v) for v in x]
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    return x


def _jitter(episodes) -> float | None:
    jit = [joint_jitter(np.asarray(ep["q"])) for ep in episodes if ep.get("q") is not None]
    jit = [j for j in jit if np.isfinite(j)]
    return float(np.mean(jit)) if jit else None


def slim(data: dict) -> dict:
    """``data`` (an eval.json) with the jitter in its seeds' metrics and fewer paths."""
    for seed in data["seeds"]:
        eps = seed["episodes"]
        for key, subset in (("q_jitter", eps), ("q_jitter_success",
                                                [e for e in eps if float(e["success"]) >= 0.5])):
            value = _jitter(subset)
            if value is not None:
                seed["metrics"].setdefault(key, value)
        for ep in eps[KEEP_PATHS:]:
            for key in PATHS:
                ep.pop(key, None)
    data["slimmed"] = {"paths_kept_per_seed": KEEP_PATHS, "dropped": list(PATHS),
                       "q_jitter": "from every episode before the paths were dropped"}
    return _round(data)


def main(src: Path, dst: Path) -> None:
    files = [p for p in src.glob("*") if p.is_file()] + list(src.glob("runs/*.json"))
    for name in ("metrics.jsonl", "selection.json", "experiment.json", "eval.json",
                 "policy/experiment.json"):  # the last: the report's sign of a finished run
        files += list(src.glob(f"runs/*/*/{name}"))
    for f in files:
        out = dst / f.relative_to(src)
        if out.exists() and out.stat().st_mtime >= f.stat().st_mtime:
            continue
        out.parent.mkdir(parents=True, exist_ok=True)
        if f.name == "eval.json":
            try:
                data = json.loads(f.read_text())
            except ValueError:  # being written
                continue
            tmp = out.with_suffix(".tmp")
            tmp.write_text(json.dumps(slim(data), separators=(",", ":")))
            tmp.replace(out)
        else:
            shutil.copy2(f, out)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
