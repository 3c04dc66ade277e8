"""The reproduction report: ``build_report(runs_dir, out)`` reads the training runs, evaluates
those without ``eval.json`` (:func:`textile_mjx.evaluate.evaluate_run`), and writes ``out/``:

    index.md                   the page: coverage, figures with captions, tables
    fig10_training_curves.png  training success and return, base vs EA (paper Fig. 10)
    fig11_stability.png        stability S over training (Fig. 11)
    fig12_radar.png            radar chart of the held-out metrics (Fig. 12)
    fig13_paths.png            3-D TCP paths among the obstacles (Fig. 13)
    fig14_joint_angles.png     joint angles along those paths (Fig. 14)
    fig19_aggregate.png        the aggregate statistics of :mod:`.aggregate` (rliable): IQM,
                               probability of improvement, performance profiles, sample
                               efficiency
    metrics.md, metrics.csv    held-out metrics, mean +- 95% CI across seeds, and the IQM and
                               probability-of-improvement tables
    claims.md                  each claim of Section 6.3 with one of four verdicts
                               (:mod:`.verdicts`), its p, stability and numbers, and the tally
                               line ``Tally (<protocol>): reproduced: N, contradicted: N,
                               equivalent: N, inconclusive: N``; with ``beside``, the claims of
                               each protocol side by side
    baselines.md               straight-line IK, trajectory optimisation and RRT-Connect beside
                               the policies, and fig15_baseline_paths.png (when the runs
                               directory holds baselines.json: python -m textile_mjx baselines)
    robustness.md              success and clearance under noise, moved obstacles and new
                               spools, and fig16_robustness.png (with robustness.json:
                               python -m textile_mjx robustness)
    cycle.md                   the whole yarn cycle stage by stage, and fig17_cycle.png (with
                               cycle.json: python -m textile_mjx cycle)
    layouts.md                 the policies trained on drawn layouts (layout_em_sac, ...) on
                               held-out layouts against their targets, beside the planners on
                               the same queries (with layout_baselines.json: python -m
                               textile_mjx baselines --experiment layout_em_sac), and
                               fig18_layouts.png

A figure no run can feed is not drawn, and the page says what it waits for; experiments without
runs are listed as missing. Modules: :mod:`.runs` (finding and reading runs), :mod:`.stats`,
:mod:`.evals` (the held-out evaluation), :mod:`.figures`, :mod:`.tables`, :mod:`.claims`
(with :mod:`.quantities`, :mod:`.rules` and :mod:`.verdicts`), :mod:`.aggregate` (Figure 19:
:mod:`.aggregate_figure`), :mod:`.baselines`,
:mod:`.robustness`, :mod:`.cycle`, :mod:`.layouts`, :mod:`.page`.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from textile_mjx.report.runs import NoRunsError, ReportError, RunFormatError

__all__ = ["PROTOCOLS", "NoRunsError", "Report", "ReportError", "RunFormatError",
           "build_report"]

#: The protocols a report names its runs by, and the label of each in the tally lines: the
#: paper's (``experiments/profiles/paper.toml``, docs/protocols.md) and ours (the experiment
#: files with their training aids, under the gpu or cpu profile).
PROTOCOLS = {"paper": "paper protocol", "ours": "ours"}


class Report(NamedTuple):
    """What :func:`build_report` wrote."""

    out: Path
    files: tuple[Path, ...]
    verdicts: list  # claims.Verdict
    evaluated_now: list[str]


def build_report(runs_dir: Path | str = "runs", out: Path | str = "report",
                 evaluate: bool = True, episodes: int = 100, log=print, protocol: str = "ours",
                 beside: dict[str, Path | str] | None = None) -> Report:
    """Build the report of the runs under ``runs_dir`` into ``out`` (see the module docstring).

    Args:
        evaluate: evaluate runs that have no ``eval.json`` (``episodes`` held-out episodes per
            seed); False leaves them out of the evaluation-based parts.
        protocol: the protocol the runs were trained under, a key of :data:`PROTOCOLS`; it
            names the tally line.
        beside: ``{protocol: runs directory}`` of runs under other protocols (never evaluated
            here: their runs need ``eval.json``), whose claims ``claims.md`` and the page show
            beside these, row by row, each protocol with its own Holm family.

    Raises:
        NoRunsError: no training run under ``runs_dir``.
        RunFormatError: a run's file is malformed.
        ReportError: evaluation was asked for but is unavailable.
    """
    from textile_mjx.experiments import EXPERIMENTS
    from textile_mjx.report import aggregate_figure, evals, figures, page, paths, runs

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    beside = dict(beside or {})
    for p in (protocol, *beside):
        if p not in PROTOCOLS:
            raise ValueError(f"unknown protocol {p!r}; valid: {', '.join(PROTOCOLS)}")
    if protocol in beside:
        raise ValueError(f"beside names the report's own protocol {protocol!r}")
    runs_dir, out = Path(runs_dir), Path(out)
    groups = runs.discover(runs_dir)
    others = {p: (Path(d), runs.discover(Path(d))) for p, d in beside.items()}
    evaluated_now = evals.evaluate_missing(groups, episodes, log) if evaluate else []
    out.mkdir(parents=True, exist_ok=True)
    names = list(EXPERIMENTS) + sorted(set(groups) - set(EXPERIMENTS))

    figs = {
        "fig10_training_curves.png": figures.fig10_training_curves(groups, out),
        "fig11_stability.png": figures.fig11_stability(groups, out),
        "fig12_radar.png": figures.fig12_radar(groups, out),
        "fig13_paths.png": paths.fig13_paths(groups, out),
        "fig14_joint_angles.png": paths.fig14_joint_angles(groups, out),
        "fig19_aggregate.png": aggregate_figure.fig_aggregate(groups, out),
    }
    extra_figs, extra_md = _beyond_the_paper(runs_dir, groups, out)
    figs.update(extra_figs)
    for file, fig in figs.items():  # a stale figure of an earlier build must not stay
        if fig is None and (out / file).exists():
            (out / file).unlink()
    metrics_md = _write_metrics(groups, names, out)
    verdicts, claims_md = _write_claims(groups, runs_dir, protocol, others, out)
    (out / "index.md").write_text(page.page_markdown(runs_dir, groups, names, figs, metrics_md,
                                                     claims_md, evaluated_now, **extra_md))
    files = [out / "index.md", out / "metrics.md", out / "metrics.csv", out / "claims.md"]
    files += [out / f"{name.removesuffix('_md')}.md" for name, md in extra_md.items()
              if md is not None]
    files += [f.path for f in figs.values() if f is not None]
    log(f"wrote {out / 'index.md'} ({len(files)} files)")
    return Report(out, tuple(files), verdicts, evaluated_now)


def _write_claims(groups: dict, runs_dir: Path, protocol: str, others: dict,
                  out: Path) -> tuple[list, str]:
    """``claims.md``: the claims of ``groups`` under ``protocol``, with those of ``others``
    (``{protocol: (runs directory, groups)}``) beside them when given; returns the verdicts
    and the claims' markdown for the page."""
    from textile_mjx.report import claims

    verdicts = claims.evaluate_claims(groups)
    claims_md = claims.claims_markdown(verdicts, PROTOCOLS[protocol])
    if others:
        by_protocol = {PROTOCOLS[protocol]: verdicts}
        by_protocol.update({PROTOCOLS[p]: claims.evaluate_claims(g)
                            for p, (_, g) in others.items()})
        where = ", ".join(f"{PROTOCOLS[p]}: `{d}`" for p, (d, _) in others.items())
        claims_md = (f"### Both protocols\n\nEach protocol's verdicts come from its own runs "
                     f"(this report's: `{runs_dir}`; {where}), each with its own Holm family.\n\n"
                     + claims.claims_side_by_side(by_protocol)
                     + f"\n### {PROTOCOLS[protocol].capitalize()}, row by row\n\n" + claims_md)
    (out / "claims.md").write_text("# The paper's claims (Section 6.3)\n\n" + claims_md)
    return verdicts, claims_md


def _write_metrics(groups: dict, names: list[str], out: Path) -> str:
    """``metrics.md`` and ``metrics.csv``; returns the key-metrics table and the aggregate
    statistics' tables (:func:`.aggregate.markdown`) for the page."""
    from textile_mjx.report import aggregate, tables

    rows = tables.metrics_rows(groups, names)
    metrics_md = tables.metrics_markdown(rows, groups, names, tables.KEY_METRICS)
    aggregate_md = aggregate.markdown(groups)  # under a "## " heading of its own
    kept_md = tables.kept_markdown(groups, names)
    kept_md = "" if kept_md is None else "## The kept policy beside the judged one\n\n" + kept_md
    (out / "metrics.md").write_text(
        "# Held-out metrics\n\n" + tables.METRICS_NOTE + "\n\n## Key metrics\n\n" + metrics_md
        + "\n" + kept_md + ("\n" if kept_md else "") + aggregate_md + "\n## Every metric\n\n"
        + tables.metrics_by_metric_markdown(rows))
    (out / "metrics.csv").write_text(tables.metrics_csv(rows))
    return (metrics_md + "\n" + kept_md.replace("## ", "### ", 1) + ("\n" if kept_md else "")
            + aggregate_md.replace("## ", "### ", 1))


def _beyond_the_paper(runs_dir: Path, groups: dict, out: Path):
    """The baselines, robustness, cycle and layouts parts, from ``baselines.json``,
    ``robustness.json``, ``cycle.json`` and ``layout_baselines.json`` in ``runs_dir`` when
    there (the layouts part also from the layout experiments' runs alone): ``(figures, {
    "baselines_md", "robustness_md", "cycle_md", "layouts_md"})`` (None where absent), each
    part's ``.md`` written."""
    from textile_mjx.report import baselines, cycle, layouts, robustness

    bl = baselines.load(runs_dir / baselines.FILE)
    rb = robustness.load(runs_dir / robustness.FILE)
    cy = cycle.load(runs_dir / cycle.FILE)
    ly = layouts.load(runs_dir / layouts.FILE)
    figs = {"fig15_baseline_paths.png": (None if bl is None else
                                         baselines.fig15_baseline_paths(bl, groups, out)),
            "fig16_robustness.png": None if rb is None else robustness.fig16_robustness(rb, out),
            "fig17_cycle.png": None if cy is None else cycle.fig17_cycle(cy, out),
            "fig18_layouts.png": layouts.fig18_layouts(groups, ly, out)}
    md = {"baselines_md": None if bl is None else baselines.comparison_markdown(bl, groups),
          "robustness_md": None if rb is None else robustness.robustness_markdown(rb),
          "cycle_md": None if cy is None else cycle.cycle_markdown(cy),
          "layouts_md": layouts.layouts_markdown(groups, ly)}
    titles = {"baselines_md": "Baselines", "robustness_md": "Robustness",
              "cycle_md": "The whole yarn cycle",
              "layouts_md": "Layouts: one policy for cells it has never seen"}
    for name, text in md.items():
        if text is not None:
            (out / f"{name.removesuffix('_md')}.md").write_text(f"# {titles[name]}\n\n{text}")
    return figs, md
