"""The claims of the paper's Section 6.3, each tested on the runs: reproduced or not, with the
numbers that decide it.

Every claim compares values per seed (the unit of replication):

* held-out evaluation metrics of ``eval.json`` (a seed's mean over its held-out episodes; for
  the properties of the planned paths the ``<name>_success`` means over the successful
  episodes, so a seed without a success gives no value);
* ``steps to 50% success``: the first env step at which a seed's training success rate (the
  trailing mean of Figure 10) reaches :data:`LEARNED`; a seed that never does counts as its
  budget (censored, so the number is a lower bound);
* ``change of S``: on a held-out stability curve (Figure 11), the mean of its last quarter minus
  the mean of its first quarter;
* ``error band``: the mean over training of the across-seed standard deviation of the training
  success rate (one number per experiment).

Decision rules (95% intervals, Student t / Welch):

* *greater* / *less*: reproduced when the interval of the difference excludes 0 on the claimed
  side; otherwise not reproduced (not significant, or significant the other way).
* *similar*: reproduced when the interval of the difference lies inside +-``margin``.
* *at least*: reproduced when every interval's lower end is >= the threshold.
* *not lower*: reproduced unless the interval of the difference lies entirely below 0.
* *decreases*: reproduced when the interval of the mean change lies below 0.
* *wider band*: reproduced when the band is wider (a direction, no test), with >= 3 seeds each.

Fewer than two seeds on a side (three for the band) or a missing experiment: ``not enough
runs``; a metric the evaluation did not record: ``not measured``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from textile_mjx.report import evals, stats
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display

__all__ = [
    "CLAIMS",
    "LEARNED",
    "NOT_ENOUGH",
    "NOT_MEASURED",
    "NOT_REPRODUCED",
    "REPRODUCED",
    "UNTESTED",
    "Claim",
    "Verdict",
    "claims_markdown",
    "evaluate_claims",
    "s_change",
    "steps_to_learn",
]

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
NOT_ENOUGH = "not enough runs"
NOT_MEASURED = "not measured"

#: Training success rate at which a seed counts as having found suitable paths.
LEARNED = 0.5
#: Margin of a *similar* claim on the success rate.
SIMILAR_MARGIN = 0.1

Groups = dict[str, ExperimentRuns]


class Values(NamedTuple):
    """Values per seed of one quantity of one experiment, and how to say them."""

    v: np.ndarray
    note: str = ""  # e.g. "2 censored"


class Verdict(NamedTuple):
    """A tested claim."""

    id: str
    figure: str
    claim: str
    test: str
    status: str
    numbers: str


# ----------------------------------------------------------------------------- quantities
def steps_to_learn(er: ExperimentRuns) -> Values:
    """Env steps per seed until the trailing-mean training success reaches :data:`LEARNED`."""
    cs = er.curves("success")
    if cs is None:
        return Values(np.zeros(0))
    window = stats.default_window(cs.x.size)
    out, censored = [], 0
    for row in cs.y:
        t = stats.steps_to_level(cs.x, stats.smooth(row, window), LEARNED)
        if math.isnan(t):
            t, censored = float(cs.x[-1]), censored + 1
        out.append(t)
    return Values(np.array(out), f"{censored} censored at the budget" if censored else "")


def s_change(er: ExperimentRuns) -> Values:
    """Per held-out stability curve: mean of its last quarter minus mean of its first quarter."""
    cs = er.curves("eval/stability")
    if cs is None:
        return Values(np.zeros(0))
    out = []
    for row in cs.y:
        y = row[np.isfinite(row)]
        if y.size < 2:
            continue
        k = max(1, y.size // 4)
        out.append(float(np.mean(y[-k:]) - np.mean(y[:k])))
    return Values(np.array(out))


def band_width(er: ExperimentRuns) -> tuple[float, int]:
    """Mean over training of the across-seed std of the training success (and the seeds)."""
    cs = er.curves("success")
    if cs is None or cs.y.shape[0] < 2:
        return math.nan, 0 if cs is None else cs.y.shape[0]
    window = stats.default_window(cs.x.size)
    sm = np.vstack([stats.smooth(r, window) for r in cs.y])
    ok = np.isfinite(sm).sum(axis=0) >= 2
    if not ok.any():
        return math.nan, cs.y.shape[0]
    return float(np.mean(np.nanstd(sm[:, ok], axis=0, ddof=1))), cs.y.shape[0]


# ----------------------------------------------------------------------------- formatting
def _g(x: float) -> str:
    if not math.isfinite(x):
        return "nan"
    if abs(x) >= 1e3:
        return f"{x:,.0f}"
    return f"{x:.3g}"


def _side(name: str, val: Values) -> str:
    m = stats.mean_ci(val.v)
    if m.n == 0:
        return f"{display(name)}: no values"
    ci = "" if not math.isfinite(m.half) else f" ± {_g(m.half)}"
    note = f", {val.note}" if val.note else ""
    return f"{display(name)} {_g(m.mean)}{ci} (n={m.n}{note})"


def _diff(d: stats.Diff) -> str:
    if not math.isfinite(d.lo):
        return f"diff {_g(d.diff)}"
    return f"diff {_g(d.diff)} [{_g(d.lo)}, {_g(d.hi)}]"


# ----------------------------------------------------------------------------- rules
Source = Callable[[ExperimentRuns], Values]


class _EvalMetric(NamedTuple):
    """Source: a held-out evaluation metric per seed."""

    metric: str

    def __call__(self, er: ExperimentRuns) -> Values:
        return Values(evals.values(er, self.metric))


def _gather(groups: Groups, names: tuple[str, ...], source: Source,
            need: int = 2) -> tuple[dict[str, Values] | None, str, str]:
    """Values of each experiment, or why there are not enough (status, numbers)."""
    missing = [n for n in names if n not in groups or not groups[n].used]
    if missing:
        return None, NOT_ENOUGH, "no finished runs of " + ", ".join(missing)
    vals = {n: source(groups[n]) for n in names}
    if isinstance(source, _EvalMetric):
        metric = source.metric
        unevaluated = [n for n in names if not groups[n].evaluated]
        if unevaluated:
            return None, NOT_ENOUGH, "not evaluated: " + ", ".join(unevaluated)
        recorded = {n for n in names for run in groups[n].evaluated
                    for seed in run.eval["seeds"] if metric in seed["metrics"]}
        if metric != "q_jitter_success" and not recorded:
            return None, NOT_MEASURED, f"eval.json records no {metric!r}"
    short = [n for n in names if np.isfinite(vals[n].v).sum() < need]
    if short:
        text = "; ".join(_side(n, vals[n]) for n in names)
        if isinstance(source, _EvalMetric) and source.metric.endswith("_success"):
            text += " (a seed without a successful episode has no value)"
        return None, NOT_ENOUGH, f"{text}; need >= {need} seeds each"
    return vals, "", ""


class Claim(NamedTuple):
    """A claim of Section 6.3 and how it is tested."""

    id: str
    figure: str
    claim: str
    test: str
    check: Callable[[Groups], tuple[str, str]]


def _pairwise(a: str, b: str, source: Source, decide: Callable, suffix: str = "") -> Callable:
    """A check of ``a`` against ``b``: the Welch interval ``d`` of ``a - b`` over seeds and the
    text naming both sides, handed to ``decide(d, text) -> (status, text)``."""

    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, (a, b), source)
        if vals is None:
            return status, text
        d = stats.welch_diff(vals[a].v, vals[b].v)
        return decide(d, f"{_side(a, vals[a])} vs {_side(b, vals[b])}; {_diff(d)}{suffix}")

    return check


def _compare(a: str, b: str, source: Source, sign: int) -> Callable[[Groups], tuple[str, str]]:
    """a > b (``sign`` +1) or a < b (-1), by the Welch interval of ``a - b``."""

    def decide(d, text):
        if (sign > 0 and d.lo > 0) or (sign < 0 and d.hi < 0):
            return REPRODUCED, text
        wrong = (sign > 0 and d.hi < 0) or (sign < 0 and d.lo > 0)
        return NOT_REPRODUCED, text + ("; significant the other way" if wrong
                                       else "; not significant")

    return _pairwise(a, b, source, decide)


def _similar(a: str, b: str, source: Source, margin: float) -> Callable:
    def decide(d, text):
        if -margin <= d.lo and d.hi <= margin:
            return REPRODUCED, text
        return NOT_REPRODUCED, text + "; the interval leaves the margin"

    return _pairwise(a, b, source, decide, f", margin ±{margin:g}")


def _not_lower(a: str, b: str, source: Source) -> Callable:
    def decide(d, text):
        if d.hi < 0:
            return NOT_REPRODUCED, text + f"; {display(a)} significantly lower"
        return REPRODUCED, text

    return _pairwise(a, b, source, decide)


def _at_least(names: tuple[str, ...], source: Source, threshold: float) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, names, source)
        if vals is None:
            return status, text
        lows = {n: stats.mean_ci(vals[n].v).lo for n in names}
        text = "; ".join(f"{_side(n, vals[n])}, lower end {_g(lows[n])}" for n in names)
        if all(lo >= threshold for lo in lows.values()):
            return REPRODUCED, text
        return NOT_REPRODUCED, text + f"; a lower end is below {threshold:g}"

    return check


def _decreases(name: str) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, (name,), s_change)
        if vals is None:
            return status, text.replace("no values", "no held-out stability curve")
        m = stats.mean_ci(vals[name].v)
        text = (f"change of S, last minus first quarter of training: "
                f"{_side(name, vals[name])}, interval [{_g(m.lo)}, {_g(m.hi)}]")
        if m.hi < 0:
            return REPRODUCED, text
        return NOT_REPRODUCED, text + ("; S rose" if m.lo > 0 else "; not significant")

    return check


def _wider_band(a: str, b: str) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        missing = [n for n in (a, b) if n not in groups or not groups[n].used]
        if missing:
            return NOT_ENOUGH, "no finished runs of " + ", ".join(missing)
        (wa, na), (wb, nb) = band_width(groups[a]), band_width(groups[b])
        text = (f"mean across-seed std of the training success: {display(a)} {_g(wa)} "
                f"(n={na}) vs {display(b)} {_g(wb)} (n={nb})")
        if na < 3 or nb < 3 or not (math.isfinite(wa) and math.isfinite(wb)):
            return NOT_ENOUGH, text + "; need >= 3 seeds each with per-seed curves"
        return (REPRODUCED if wa > wb else NOT_REPRODUCED), text + "; direction only, no test"

    return check


# ----------------------------------------------------------------------------- the claims
def _ea_vs_base(algos: tuple[str, ...], specs: list[tuple]) -> list[Claim]:
    """One claim per algorithm and ``(id, figure, text, metric, sign)``: EA vs base."""
    out = []
    for cid, fig, text, metric, sign in specs:
        rel = ">" if sign > 0 else "<"
        for a in algos:
            ea, base = display(f"ea_{a}"), display(a)
            out.append(Claim(f"{cid}-{a}", fig, f"{text}: {ea} vs {base}",
                             f"held-out {metric}: {ea} {rel} {base}",
                             _compare(f"ea_{a}", a, _EvalMetric(metric), sign)))
    return out


def _fig10_claims() -> list[Claim]:
    """C1-C10: the training curves of the base and EA versions (Fig. 10)."""
    learn = steps_to_learn
    succ = _EvalMetric("success")
    return [
        Claim("C1", "Fig. 10a", "PPO and EA-PPO both learn appropriate paths",
              f"held-out success rate, 95% CI lower end >= {LEARNED:g} for both",
              _at_least(("ppo", "ea_ppo"), succ, LEARNED)),
        Claim("C2", "Fig. 10a", "PPO and EA-PPO converge to similar levels",
              f"held-out success rate similar (margin ±{SIMILAR_MARGIN:g}; the base and EA "
              "rewards are not on one scale, so the success rate stands in for the reward)",
              _similar("ea_ppo", "ppo", succ, SIMILAR_MARGIN)),
        Claim("C3", "Fig. 10a", "EA-PPO converges more slowly than PPO",
              "env steps to 50% training success: EA-PPO > PPO", _compare("ea_ppo", "ppo",
                                                                          learn, +1)),
        Claim("C4", "Fig. 10b", "SAC and EA-SAC perform similarly",
              f"held-out success rate similar (margin ±{SIMILAR_MARGIN:g})",
              _similar("ea_sac", "sac", succ, SIMILAR_MARGIN)),
        Claim("C5", "Fig. 10b", "EA-SAC needs more steps to find suitable paths than SAC",
              "env steps to 50% training success: EA-SAC > SAC",
              _compare("ea_sac", "sac", learn, +1)),
        Claim("C6", "Fig. 10c", "EA-DDPG spends longer exploring than DDPG",
              "env steps to 50% training success: EA-DDPG > DDPG",
              _compare("ea_ddpg", "ddpg", learn, +1)),
        Claim("C7", "Fig. 10c", "EA-DDPG has a larger error band than DDPG",
              "mean across-seed std of the training success: EA-DDPG > DDPG",
              _wider_band("ea_ddpg", "ddpg")),
        Claim("C8", "Fig. 10d", "TD3 converges faster than DDPG",
              "env steps to 50% training success: TD3 < DDPG",
              _compare("td3", "ddpg", learn, -1)),
        Claim("C9", "Fig. 10d", "EA-TD3 converges faster than EA-DDPG",
              "env steps to 50% training success: EA-TD3 < EA-DDPG",
              _compare("ea_td3", "ea_ddpg", learn, -1)),
        Claim("C10", "Fig. 10d", "EA-TD3 still needs more steps than TD3",
              "env steps to 50% training success: EA-TD3 > TD3",
              _compare("ea_td3", "td3", learn, +1)),
    ]


def _ea_path_claims() -> list[Claim]:
    """C11-C17: the EA versions' stability over training and their paths (Figs. 11-12, text)."""
    algos, out = ("ppo", "sac", "ddpg", "td3"), []
    for a in algos:
        ea = display(f"ea_{a}")
        out.append(Claim(f"C11-{a}", "Fig. 11", f"S decreases during training ({ea})",
                         "held-out S: last quarter minus first quarter of training < 0",
                         _decreases(f"ea_{a}")))
    out += _ea_vs_base(algos, [
        ("C12", "Fig. 12", "the EA version plans longer paths", "path_length_success", +1),
        ("C13", "Fig. 12", "the EA version takes longer to execute (motion time f1)",
         "f1_success", +1),
        ("C14", "Fig. 12", "the EA version needs more steps", "steps_success", +1),
    ])
    speed = _EvalMetric("joint_speed_success")
    for a in ("sac", "ddpg", "td3"):
        out.append(Claim(f"C15-{a}", "text",
                         f"the EA version moves the joints slower: {display('ea_' + a)} vs "
                         f"{display(a)}", f"held-out joint_speed_success: {display('ea_' + a)} < "
                         f"{display(a)}", _compare(f"ea_{a}", a, speed, -1)))
    out.append(Claim("C15-ppo", "text", "except EA-PPO: its joints are not slower than PPO's",
                     "held-out joint_speed_success: EA-PPO not significantly below PPO",
                     _not_lower("ea_ppo", "ppo", speed)))
    out += _ea_vs_base(algos, [
        ("C16", "text", "the EA version has more stable IK solutions (lower S)",
         "stability_success", -1),
        ("C17", "text", "the EA version uses less energy (joint mileage f2)", "f2_success", -1),
    ])
    return out


def _em_claims() -> list[Claim]:
    """C18-C20: the EM versions' paths and joint angles against the base (Figs. 13-14)."""
    out = []
    for a in ("sac", "ddpg"):
        em, base = f"em_{a}", a
        out.append(Claim(f"C18-{a}", "Fig. 13", f"{display(em)} keeps a greater distance "
                         f"from obstacles than {display(base)}",
                         f"held-out min_clearance_success: {display(em)} > {display(base)}",
                         _compare(em, base, _EvalMetric("min_clearance_success"), +1)))
        out.append(Claim(f"C19-{a}", "Fig. 13", f"{display(em)} plans more circuitous paths "
                         f"than {display(base)}",
                         f"held-out path_length_success: {display(em)} > {display(base)}",
                         _compare(em, base, _EvalMetric("path_length_success"), +1)))
        out.append(Claim(f"C20-{a}", "Fig. 14", f"{display(em)}'s joint angles are smoother "
                         f"(less jitter) than {display(base)}'s",
                         f"held-out q_jitter_success: {display(em)} < {display(base)}",
                         _compare(em, base, _EvalMetric("q_jitter_success"), -1)))
    return out


def _claims() -> list[Claim]:
    return _fig10_claims() + _ea_path_claims() + _em_claims()


#: Every tested claim, in the order of Section 6.3.
CLAIMS: tuple[Claim, ...] = tuple(_claims())

#: The decision rules, as the claims page states them.
RULES = (
    "*greater* / *less*: reproduced when the interval of the difference excludes 0 on the "
    "claimed side; otherwise not reproduced (not significant, or significant the other way)",
    f"*similar*: reproduced when the interval of the difference lies within ±{SIMILAR_MARGIN:g}",
    "*at least*: reproduced when every 95% CI lower end reaches the threshold",
    "*not lower*: reproduced unless the interval of the difference lies entirely below 0",
    "*decreases*: reproduced when the 95% CI of the mean change lies below 0",
    "*wider band*: reproduced when the band is wider (direction only, no test; >= 3 seeds each)",
    f"steps to {LEARNED:.0%} training success: first env step at which a seed's trailing-mean "
    "training success rate reaches it; a seed that never does counts as its budget (censored)",
    "path properties (length, time, steps, joint speed, S, mileage, clearance, jitter) are "
    "each seed's means over its successful held-out episodes (the `_success` metrics)",
    "not enough runs: an experiment has no finished or no evaluated runs, or fewer than 2 "
    "seeds (3 for the band) give the value; not measured: eval.json does not record the metric",
)

#: Statements of Section 6.3 that the runs cannot test (no quantity measures them here).
UNTESTED = (
    "EA explores the environment 'deeper and more comprehensively' (no measure of exploration "
    "depth is defined)",
    "EA reduces repetitions and the overall lead time over a whole task cycle (only segment 1, "
    "A to B, is trained)",
    "smoother paths extend the motors' lifespan and lower wear (no motor model)",
    "EM-SAC and EM-DDPG paths are 'more streamlined' (Fig. 13, visual; C20 tests joint jitter)",
)


def evaluate_claims(groups: Groups, claims: tuple[Claim, ...] = CLAIMS) -> list[Verdict]:
    """Test every claim on ``groups`` (the experiments' runs)."""
    out = []
    for c in claims:
        status, numbers = c.check(groups)
        out.append(Verdict(c.id, c.figure, c.claim, c.test, status, numbers))
    return out


def claims_markdown(verdicts: list[Verdict]) -> str:
    """The claims table, a count per status, the decision rules and the untested claims."""
    counts = {s: sum(v.status == s for v in verdicts)
              for s in (REPRODUCED, NOT_REPRODUCED, NOT_ENOUGH, NOT_MEASURED)}
    lines = ["Tally: " + ", ".join(f"{k}: {n}" for k, n in counts.items()) + ".", "",
             "| id | figure | claim (Section 6.3) | test | result | numbers |",
             "|---|---|---|---|---|---|"]
    for v in verdicts:
        status = f"**{v.status}**" if v.status == REPRODUCED else v.status
        lines.append(f"| {v.id} | {v.figure} | {v.claim} | {v.test} | {status} | "
                     f"{v.numbers.replace('|', '/')} |")
    lines += ["", "Values are per seed: mean ± 95% CI (Student t); a difference carries its "
              "Welch 95% interval. Decision rules:", ""]
    lines += [f"- {r}" for r in RULES]
    lines += ["", "Not testable with these runs:", ""]
    lines += [f"- {u}" for u in UNTESTED]
    return "\n".join(lines) + "\n"
