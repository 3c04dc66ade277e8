"""The robustness section of the report: ``robustness.json`` (``python -m textile_mjx
robustness``) as a table and Figure 16 (success and clearance against each perturbation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from textile_mjx.report.figures import FigureOut, _save
from textile_mjx.report.runs import load_result
from textile_mjx.report.tables import display

__all__ = ["FILE", "fig16_robustness", "load", "robustness_markdown"]

FILE = "robustness.json"
UNITS = {"observation": "sensing noise sigma [mm]",
         "actuation": "actuation noise sigma [mm]",
         "obstacles": "obstacles moved by [mm]",
         "spool_region": "spool up to [mm] outside Region 1"}


def load(path: Path) -> dict | None:
    """``robustness.json`` or None when there is none; a named error when it is malformed."""
    return load_result(path, "robustness", lambda d: d["schema"] == 1 and all(
        "records" in p for p in d["policies"]))


def _series(data: dict):
    """``{perturbation: {experiment: [(level, record), ...]}}`` (seeds pooled per level)."""
    out: dict = {}
    for pol in data["policies"]:
        for r in pol["records"]:
            out.setdefault(r["perturbation"], {}).setdefault(pol["experiment"], []).append(r)
    for per_exp in out.values():
        for exp, recs in per_exp.items():
            by_level: dict = {}
            for r in recs:
                by_level.setdefault(r["level"], []).append(r)
            per_exp[exp] = [(lvl, _pool(rs)) for lvl, rs in sorted(by_level.items())]
    return out


def _pool(records: list[dict]) -> dict:
    """Records of one level over several seeds as one (episode-weighted rates)."""
    from textile_mjx.evaluate.metrics import wilson

    n = sum(r["episodes"] for r in records)
    s = sum(r["success"] * r["episodes"] for r in records)
    c = sum(r["collision"] * r["episodes"] for r in records)
    d = sum(r["min_clearance_mean"] * r["episodes"] for r in records) / n
    return {"episodes": n, "success": s / n, "success_ci95": wilson(s, n),
            "collision": c / n, "min_clearance_mean": d,
            "min_clearance_min": min(r["min_clearance_min"] for r in records)}


def robustness_markdown(data: dict) -> str:
    """One table per perturbation: success [95% CI], collision, clearance per experiment."""
    seeds = sorted({(p["experiment"], p["seed_index"]) for p in data["policies"]})
    lines = [f"{len(seeds)} policies ({', '.join(f'{display(e)} seed {i}' for e, i in seeds)}),"
             f" {data['episodes']} held-out spools per level (obstacles: {data['draws']} moved"
             " layouts, each on every spool); success with its Wilson 95% interval; clearance:"
             " the episodes' minimum distance to the obstacles, mean (lowest).", ""]
    for name, per_exp in _series(data).items():
        lines += [f"**{UNITS.get(name, name)}**", "",
                  "| experiment | level | success [95% CI] | collision | clearance [m] |",
                  "|---|---|---|---|---|"]
        for exp, pts in per_exp.items():
            for lvl, r in pts:
                lo, hi = r["success_ci95"]
                lines.append(f"| {display(exp)} | {lvl * 1000:g} | {r['success']:.2f} "
                             f"[{lo:.2f}, {hi:.2f}] | {r['collision']:.2f} | "
                             f"{r['min_clearance_mean']:.3f} ({r['min_clearance_min']:.3f}) |")
        lines.append("")
    return "\n".join(lines)


def fig16_robustness(data: dict, out: Path) -> FigureOut:
    """Success (top) and mean minimum clearance (bottom) against each perturbation's level."""
    series = _series(data)
    names = [n for n in UNITS if n in series] + sorted(set(series) - set(UNITS))
    fig = Figure(figsize=(3.6 * len(names), 6.4), layout="constrained")
    axes = fig.subplots(2, len(names), squeeze=False)
    for j, name in enumerate(names):
        for exp, pts in series[name].items():
            x = np.array([lvl * 1000 for lvl, _ in pts])
            s = np.array([r["success"] for _, r in pts])
            lo = np.array([r["success_ci95"][0] for _, r in pts])
            hi = np.array([r["success_ci95"][1] for _, r in pts])
            line = axes[0, j].plot(x, s, "o-", label=display(exp))[0]
            axes[0, j].fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
            axes[1, j].plot(x, [r["min_clearance_mean"] * 1000 for _, r in pts], "o-",
                            color=line.get_color())
        axes[0, j].set(title=UNITS.get(name, name), ylim=(-0.03, 1.03), ylabel="success")
        axes[1, j].set(xlabel=UNITS.get(name, name), ylabel="mean min clearance [mm]")
        axes[1, j].axhline(0, color="k", lw=0.8)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Robustness of the trained policies (held-out spools)")
    path = _save(fig, out / "fig16_robustness.png")
    caption = ("Figure 16 (beyond the paper). Held-out success (Wilson 95% band) and the mean of "
               "each episode's minimum clearance to the obstacles, against sensing noise on the "
               "TCP and B, noise on the executed TCP step, obstacles (beams and the four "
               "obstacles) moved horizontally, and spools placed outside Region 1; level 0 is "
               "the nominal evaluation. " + robustness_markdown(data).splitlines()[0])
    return FigureOut(path, caption)
