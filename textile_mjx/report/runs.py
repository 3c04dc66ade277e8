"""Finding and reading training runs: ``runs/<experiment>/<run-id>/`` as written by
:func:`textile_mjx.train.run` (``experiment.json``, ``metrics.jsonl``, ``policy/``) plus the
held-out evaluation ``eval.json`` of :func:`textile_mjx.evaluate.evaluate_run`.

Which runs feed the report: per experiment, the finished runs (``policy/`` written) with the
largest training budget (``run.total_steps``); a run whose ``experiment.json`` is identical to
another's is the same training again (training is deterministic given the seed), so only one of
them counts. Every run left out is listed with the reason.

Curves: a metric of ``metrics.jsonl`` is read per seed where the runner logged it per seed
(``<key>_per_seed``), else as one curve per run (the mean over its seeds). Episode statistics
(return, length, success, collision) of an update that ended no episode are missing (NaN), not 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = [
    "EPISODE_KEYS",
    "CurveSet",
    "ExperimentRuns",
    "NoRunsError",
    "ReportError",
    "Run",
    "RunFormatError",
    "check_eval",
    "discover",
    "load_run",
]

#: Training metrics that describe the episodes ended during an update.
EPISODE_KEYS = ("episode_return", "episode_length", "success", "collision")
EPISODE_KEYS += tuple(k + "_from_a" for k in EPISODE_KEYS)  # episodes that started near A


class ReportError(Exception):
    """Base class of the report's errors."""


class NoRunsError(ReportError, FileNotFoundError):
    """No training run was found where the report looked."""


class RunFormatError(ReportError, ValueError):
    """A run's file is malformed (the message names the file and what is wrong)."""


def load_result(path: Path, kind: str, valid) -> dict | None:
    """A result file beside the runs (``baselines.json``, ``robustness.json``, ...): its JSON,
    or None when there is none; :class:`RunFormatError` naming ``kind`` when it does not parse
    or ``valid(data)`` is false or raises ``KeyError``/``TypeError``."""
    import json

    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        ok = valid(data)
    except (ValueError, KeyError, TypeError) as err:
        raise RunFormatError(f"{path}: not a {kind} file ({err})") from err
    if not ok:
        raise RunFormatError(f"{path}: not a {kind} file (unknown schema or missing parts)")
    return data


@dataclass
class Run:
    """One training run: its experiment spec, its metrics rows and (if any) its evaluation."""

    experiment: str
    run_id: str
    path: Path
    spec: dict
    rows: list[dict]
    eval: dict | None = None
    eval_path: Path | None = field(default=None, repr=False)
    derived: dict = field(default_factory=dict, repr=False)  # caches of values read off eval

    @property
    def label(self) -> str:
        return f"{self.experiment}/{self.run_id}"

    @property
    def seeds(self) -> int:
        return int(self.spec["run"]["seeds"])

    @property
    def total_steps(self) -> int:
        return int(self.spec["run"]["total_steps"])

    @property
    def env_steps(self) -> int:
        """Env steps per seed trained (the last metrics row)."""
        return int(self.rows[-1]["env_steps"]) if self.rows else 0

    @property
    def finished(self) -> bool:
        return (self.path / "policy").is_dir()

    def selection(self) -> dict | None:
        """``selection.json`` (:mod:`textile_mjx.selection`: the kept policies' update, env
        steps and held-out evaluation per seed), None when the run has none.

        Raises:
            RunFormatError: it is not a JSON object with ``judged``, ``env_steps_per_seed``
                and ``held_out.success`` lists covering the evaluated seeds.
        """
        path = self.path / "selection.json"
        if not path.is_file():
            return None
        doc = _read_json(path)
        try:
            n = min(len(doc["held_out"]["success"]), len(doc["env_steps_per_seed"]))
            str(doc["judged"])
        except (KeyError, TypeError) as err:
            raise RunFormatError(f"{path}: not a selection.json ({err!r})") from err
        seeds = [int(s["seed_index"]) for s in (self.eval or {}).get("seeds", [])]
        if any(i >= n for i in seeds):
            raise RunFormatError(f"{path}: no entry for seed {max(seeds)}")
        return doc

    def diverged(self) -> dict[int, int]:
        """``{seed index: env steps}``: the seeds whose training losses turned non-finite (a
        ``*loss_per_seed`` entry of a metrics row NaN or infinite), each with the env steps of
        the first row that shows it; ``{}`` when none did.

        Example:
            >>> rows = [{"env_steps": 800, "critic_loss_per_seed": [0.1, 0.2]},
            ...         {"env_steps": 1600, "critic_loss_per_seed": [float("nan"), 0.2]}]
            >>> Run("em_td3", "r", Path("."), {}, rows).diverged()
            {0: 1600}
        """
        first: dict[int, int] = {}
        for row in self.rows:
            for key, vals in row.items():
                if not key.endswith("loss_per_seed") or not isinstance(vals, list):
                    continue
                for i, v in enumerate(vals):
                    if i not in first and (v is None or not math.isfinite(float(v))):
                        first[i] = int(row["env_steps"])
        return dict(sorted(first.items()))

    def diverged_text(self) -> str:
        """``"seeds 4, 6 diverged (non-finite losses from 24,800, 20,800 env steps)"``, or
        ``""``."""
        d = self.diverged()
        if not d:
            return ""
        word = "seed" if len(d) == 1 else "seeds"
        return (f"{word} {', '.join(map(str, d))} diverged (non-finite losses from "
                f"{', '.join(f'{v:,}' for v in d.values())} env steps)")

    def series(self, key: str) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(x, y, per_seed)``: env steps ``(T,)`` and values ``(n, T)`` of metric ``key``.

        ``n`` is the number of seeds where ``<key>_per_seed`` is logged (``per_seed`` True),
        else 1 (the seeds' mean). Rows without the key are dropped; episode statistics of rows
        that ended no episode are NaN.
        """
        per_key = f"{key}_per_seed"
        per_seed = any(per_key in r for r in self.rows)
        use = [r for r in self.rows if (per_key if per_seed else key) in r]
        x = np.array([r["env_steps"] for r in use], dtype=np.float64)
        if per_seed:
            y = np.array([r[per_key] for r in use], dtype=np.float64).T.reshape(-1, len(use))
        else:
            y = np.array([[r[key] for r in use]], dtype=np.float64).reshape(1, len(use))
        if key in EPISODE_KEYS:
            ep = self._episodes(use, y.shape[0], "_from_a" if key.endswith("_from_a") else "")
            y = np.where(ep > 0, y, np.nan)
        return x, y, per_seed

    def _episodes(self, rows: list[dict], n: int, suffix: str = "") -> np.ndarray:
        count = "episodes" + suffix
        if rows and all(f"{count}_per_seed" in r for r in rows) and n > 1:
            return np.array([r[f"{count}_per_seed"] for r in rows], dtype=np.float64).T
        ep = np.array([r.get(count, 1.0) for r in rows], dtype=np.float64)
        return np.broadcast_to(ep, (n, len(rows)))


class CurveSet(NamedTuple):
    """Curves of one metric of one experiment on a common env-step grid."""

    x: np.ndarray  # (T,) env steps per seed
    y: np.ndarray  # (n_curves, T)
    per_seed: bool  # every curve is one seed (else some are a run's mean over seeds)
    runs: tuple[str, ...]  # labels of the runs that fed it


@dataclass
class ExperimentRuns:
    """The runs of one experiment that feed the report, and those left out (with why)."""

    name: str
    used: list[Run]
    skipped: list[tuple[str, str]]

    @property
    def seeds(self) -> int:
        return sum(r.seeds for r in self.used)

    @property
    def env_steps(self) -> int:
        return max((r.env_steps for r in self.used), default=0)

    @property
    def evaluated(self) -> list[Run]:
        return [r for r in self.used if r.eval is not None]

    def curves(self, key: str) -> CurveSet | None:
        """Metric ``key`` of every used run (see :meth:`Run.series`); None where never logged."""
        parts = []
        for run in self.used:
            x, y, per_seed = run.series(key)
            if x.size:
                parts.append((x, y, per_seed, run.label))
        if not parts:
            return None
        grid = parts[0][0]
        same = all(p[0].shape == grid.shape and np.array_equal(p[0], grid) for p in parts)
        if not same:  # runs logged on different grids: interpolate onto their overlap
            lo = max(p[0][0] for p in parts)
            hi = min(p[0][-1] for p in parts)
            grid = np.unique(np.concatenate([p[0] for p in parts]))
            grid = grid[(grid >= lo) & (grid <= hi)]
        ys = []
        for x, y, _, _ in parts:
            for row in y:
                ys.append(row if same else _interp(grid, x, row))
        return CurveSet(grid, np.vstack(ys), all(p[2] for p in parts),
                        tuple(p[3] for p in parts))

    def first_curves(self, *keys: str) -> tuple[str | None, CurveSet | None]:
        """The first of ``keys`` that was logged, and its :meth:`curves`; (None, None) if none
        was (e.g. ``("success_from_a", "success")``: runs without exploring starts lack the
        first)."""
        for key in keys:
            cs = self.curves(key)
            if cs is not None:
                return key, cs
        return None, None


def _interp(grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(grid.shape, np.nan)
    out = np.interp(grid, x[ok], y[ok])
    out[(grid < x[ok][0]) | (grid > x[ok][-1])] = np.nan
    return out


# ----------------------------------------------------------------------------- reading
def _read_rows(path: Path) -> list[dict]:
    lines = path.read_text().splitlines()
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            if i == len(lines) - 1:  # a last line cut short by a kill
                break
            raise RunFormatError(f"{path}:{i + 1}: not JSON ({err})") from err
        if not isinstance(row, dict) or "env_steps" not in row:
            raise RunFormatError(f"{path}:{i + 1}: a metrics row needs 'env_steps'")
        rows.append(row)
    return rows


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunFormatError(f"{path}: not JSON ({err})") from err
    if not isinstance(data, dict):
        raise RunFormatError(f"{path}: expected a JSON object")
    return data


def check_eval(data: dict, path: Path) -> dict:
    """Named errors for an ``eval.json`` without the fields the report reads."""
    seeds = data.get("seeds")
    if not isinstance(seeds, list) or not seeds:
        raise RunFormatError(f"{path}: 'seeds' must be a non-empty list")
    for i, s in enumerate(seeds):
        for key in ("seed_index", "metrics", "episodes"):
            if key not in s:
                raise RunFormatError(f"{path}: seeds[{i}] has no {key!r}")
        if not isinstance(s["metrics"], dict):
            raise RunFormatError(f"{path}: seeds[{i}].metrics must be an object")
    return data


def load_run(path: Path | str) -> Run:
    """Read one run directory (``experiment.json``, ``metrics.jsonl``, ``eval.json`` if any)."""
    path = Path(path)
    spec_file, metrics_file = path / "experiment.json", path / "metrics.jsonl"
    for f in (spec_file, metrics_file):
        if not f.is_file():
            raise RunFormatError(f"{path} is not a training run: {f.name} missing")
    spec = _read_json(spec_file)
    for key in ("name", "run"):
        if key not in spec:
            raise RunFormatError(f"{spec_file}: no {key!r}")
    eval_file = path / "eval.json"
    ev = check_eval(_read_json(eval_file), eval_file) if eval_file.is_file() else None
    return Run(spec["name"], path.name, path, spec, _read_rows(metrics_file), ev,
               eval_file if ev is not None else None)


def _select(name: str, runs: list[Run]) -> ExperimentRuns:
    skipped: list[tuple[str, str]] = []
    ok = []
    for run in runs:
        if not run.rows:
            skipped.append((run.run_id, "no metrics rows"))
        elif not run.finished:
            div = run.diverged_text()
            div = f"; {div}" if div else ""
            skipped.append((run.run_id, f"unfinished (no policy/ yet; {run.env_steps:,} of "
                                        f"{run.total_steps:,} env steps{div})"))
        else:
            ok.append(run)
    if ok:
        budget = max(r.total_steps for r in ok)
        for r in [r for r in ok if r.total_steps < budget]:
            skipped.append((r.run_id, f"smaller budget ({r.total_steps:,} < {budget:,} steps)"))
        ok = [r for r in ok if r.total_steps == budget]
    used: list[Run] = []
    seen: dict[str, Run] = {}
    # prefer an evaluated run among duplicates, then the newest
    for run in sorted(ok, key=lambda r: (r.eval is not None, r.run_id), reverse=True):
        key = json.dumps(run.spec, sort_keys=True)
        if key in seen:
            skipped.append((run.run_id, f"same experiment and seeds as {seen[key].run_id}"))
            continue
        seen[key] = run
        used.append(run)
    used.sort(key=lambda r: r.run_id)
    return ExperimentRuns(name, used, skipped)


def discover(runs_dir: Path | str) -> dict[str, ExperimentRuns]:
    """Every experiment with runs under ``runs_dir`` (see the module docstring).

    Raises:
        NoRunsError: ``runs_dir`` does not exist or holds no run with ``metrics.jsonl``.
        RunFormatError: a run's files are malformed.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise NoRunsError(f"no runs directory {runs_dir} (train first: make train EXP=...)")
    by_exp: dict[str, list[Run]] = {}
    for metrics in sorted(runs_dir.glob("*/*/metrics.jsonl")):
        run = load_run(metrics.parent)
        by_exp.setdefault(run.experiment, []).append(run)
    if not by_exp:
        raise NoRunsError(f"no training runs under {runs_dir} (expected "
                          f"{runs_dir}/<experiment>/<run-id>/metrics.jsonl; train first)")
    return {name: _select(name, runs) for name, runs in sorted(by_exp.items())}
