"""The claims of the paper's Section 6.3, each tested on the runs, with the numbers that decide
it: reproduced, contradicted, equivalent or inconclusive. A row the runs cannot judge (not
enough runs, or the metric not measured) is inconclusive, its numbers saying why.

The per-seed quantities, margins and decision rules are in :mod:`textile_mjx.report.rules`;
Holm's correction and the bootstrap stability in :mod:`textile_mjx.report.verdicts`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from textile_mjx.report import verdicts as vd
from textile_mjx.report.quantities import LEARNED, MARGINS, EvalMetric
from textile_mjx.report.rules import (
    RULES,
    Claim,
    Groups,
    at_least,
    compare,
    compare_steps,
    decreases,
    not_lower,
    similar,
    wider_band,
)
from textile_mjx.report.tables import display

__all__ = [
    "CLAIMS",
    "UNTESTED",
    "Verdict",
    "claims_markdown",
    "claims_side_by_side",
    "evaluate_claims",
    "tally",
    "tally_lines",
]


class Verdict(NamedTuple):
    """A tested claim: its verdict (``status``, one of
    :data:`~textile_mjx.report.verdicts.VERDICTS`), the numbers, the Holm-adjusted p of the
    test that decided it and the verdict's bootstrap stability (both NaN where not judged).

    ``missing`` is ``""`` for a judged row, else why it could not be judged
    (:data:`~textile_mjx.report.verdicts.NOT_ENOUGH` or
    :data:`~textile_mjx.report.verdicts.NOT_MEASURED`; ``status`` is then inconclusive).
    """

    id: str
    figure: str
    claim: str
    test: str
    status: str
    numbers: str
    p: float = math.nan
    stability: float = math.nan
    missing: str = ""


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
                             compare(f"ea_{a}", a, EvalMetric(metric), sign)))
    return out


def _fig10_claims() -> list[Claim]:
    """C1-C10: the training curves of the base and EA versions (Fig. 10)."""
    succ = EvalMetric("success")
    margin = MARGINS["success"]
    return [
        Claim("C1", "Fig. 10a", "PPO and EA-PPO both learn appropriate paths",
              f"held-out success rate above {LEARNED:g} for both (one-sided t, each)",
              at_least(("ppo", "ea_ppo"), succ, LEARNED)),
        Claim("C2", "Fig. 10a", "PPO and EA-PPO converge to similar levels",
              f"held-out success rate similar (margin {margin.text()}; the base and EA "
              "rewards are not on one scale, so the success rate stands in for the reward)",
              similar("ea_ppo", "ppo", succ, margin)),
        Claim("C3", "Fig. 10a", "EA-PPO converges more slowly than PPO",
              "env steps to 50% training success: EA-PPO > PPO",
              compare_steps("ea_ppo", "ppo", +1)),
        Claim("C4", "Fig. 10b", "SAC and EA-SAC perform similarly",
              f"held-out success rate similar (margin {margin.text()})",
              similar("ea_sac", "sac", succ, margin)),
        Claim("C5", "Fig. 10b", "EA-SAC needs more steps to find suitable paths than SAC",
              "env steps to 50% training success: EA-SAC > SAC",
              compare_steps("ea_sac", "sac", +1)),
        Claim("C6", "Fig. 10c", "EA-DDPG spends longer exploring than DDPG",
              "env steps to 50% training success: EA-DDPG > DDPG",
              compare_steps("ea_ddpg", "ddpg", +1)),
        Claim("C7", "Fig. 10c", "EA-DDPG has a larger error band than DDPG",
              "mean across-seed std of the training success: EA-DDPG > DDPG",
              wider_band("ea_ddpg", "ddpg")),
        Claim("C8", "Fig. 10d", "TD3 converges faster than DDPG",
              "env steps to 50% training success: TD3 < DDPG",
              compare_steps("td3", "ddpg", -1)),
        Claim("C9", "Fig. 10d", "EA-TD3 converges faster than EA-DDPG",
              "env steps to 50% training success: EA-TD3 < EA-DDPG",
              compare_steps("ea_td3", "ea_ddpg", -1)),
        Claim("C10", "Fig. 10d", "EA-TD3 still needs more steps than TD3",
              "env steps to 50% training success: EA-TD3 > TD3",
              compare_steps("ea_td3", "td3", +1)),
    ]


def _ea_path_claims() -> list[Claim]:
    """C11-C17: the EA versions' stability over training and their paths (Figs. 11-12, text)."""
    algos, out = ("ppo", "sac", "ddpg", "td3"), []
    for a in algos:
        ea = display(f"ea_{a}")
        out.append(Claim(f"C11-{a}", "Fig. 11", f"S decreases during training ({ea})",
                         "S during training: last quarter minus first quarter < 0",
                         decreases(f"ea_{a}")))
    out += _ea_vs_base(algos, [
        ("C12", "Fig. 12", "the EA version plans longer paths", "path_length_success", +1),
        ("C13", "Fig. 12", "the EA version takes longer to execute (motion time f1)",
         "f1_success", +1),
        ("C14", "Fig. 12", "the EA version needs more steps", "steps_success", +1),
    ])
    speed = EvalMetric("joint_speed_success")
    for a in ("sac", "ddpg", "td3"):
        out.append(Claim(f"C15-{a}", "text",
                         f"the EA version moves the joints slower: {display('ea_' + a)} vs "
                         f"{display(a)}", f"held-out joint_speed_success: {display('ea_' + a)} < "
                         f"{display(a)}", compare(f"ea_{a}", a, speed, -1)))
    out.append(Claim("C15-ppo", "text", "except EA-PPO: its joints are not slower than PPO's",
                     "held-out joint_speed_success: EA-PPO not below PPO by more than the margin",
                     not_lower("ea_ppo", "ppo", speed)))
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
                         compare(em, base, EvalMetric("min_clearance_success"), +1)))
        out.append(Claim(f"C19-{a}", "Fig. 13", f"{display(em)} plans more circuitous paths "
                         f"than {display(base)}",
                         f"held-out path_length_success: {display(em)} > {display(base)}",
                         compare(em, base, EvalMetric("path_length_success"), +1)))
        out.append(Claim(f"C20-{a}", "Fig. 14", f"{display(em)}'s joint angles are smoother "
                         f"(less jitter) than {display(base)}'s",
                         f"held-out q_jitter_success: {display(em)} < {display(base)}",
                         compare(em, base, EvalMetric("q_jitter_success"), -1)))
    return out


def _claims() -> list[Claim]:
    return _fig10_claims() + _ea_path_claims() + _em_claims()


#: Every tested claim, in the order of Section 6.3.
CLAIMS: tuple[Claim, ...] = tuple(_claims())

#: Statements of Section 6.3 that the runs cannot test (no quantity measures them here).
UNTESTED = (
    "EA explores the environment 'deeper and more comprehensively' (no measure of exploration "
    "depth is defined)",
    "EA reduces repetitions and the overall lead time over a whole task cycle (only segment 1, "
    "A to B, is trained)",
    "smoother paths extend the motors' lifespan and lower wear (no motor model)",
    "EM-SAC and EM-DDPG paths are 'more streamlined' (Fig. 13, visual; C20 tests joint jitter)",
)


def evaluate_claims(groups: Groups, claims: tuple[Claim, ...] = CLAIMS, alpha: float = vd.ALPHA,
                    resamples: int = vd.RESAMPLES, seed: int = 0) -> list[Verdict]:
    """Test every claim on ``groups`` (the experiments' runs): one :class:`Verdict` per claim,
    in order.

    The rows with data form one Holm family at ``alpha`` (the rows of one protocol), each
    verdict's stability over ``resamples`` bootstrap resamples seeded by ``seed``
    (:func:`textile_mjx.report.verdicts.decide`); a row without the data is inconclusive,
    ``missing`` saying why.
    """
    evidence = {c.id: c.check(groups) for c in claims}
    trials = {k: e.trial for k, e in evidence.items() if e.trial is not None}
    decided = dict(zip(trials, vd.decide(trials, alpha, resamples, seed), strict=True))
    out = []
    for c in claims:
        e = evidence[c.id]
        if c.id not in decided:
            why = e.missing or vd.NOT_ENOUGH
            numbers = f"Not judged ({why}), so inconclusive: {e.numbers}."
            out.append(Verdict(c.id, c.figure, c.claim, c.test, vd.INCONCLUSIVE, numbers,
                               missing=why))
            continue
        d = decided[c.id]
        numbers = f"{e.numbers}; {d.test} p {d.p:.2g} (Holm over {len(trials)} rows)"
        numbers += "" if math.isnan(d.stability) else f", stability {d.stability:.2f}"
        numbers += f"; {d.why}" if d.why else ""
        out.append(Verdict(c.id, c.figure, c.claim, c.test, d.verdict, numbers, d.p,
                           d.stability))
    return out


_MISSING = (vd.NOT_ENOUGH, vd.NOT_MEASURED)


def tally(verdicts: list[Verdict]) -> dict[str, int]:
    """Rows per verdict: all four of :data:`~textile_mjx.report.verdicts.VERDICTS`, summing to
    ``len(verdicts)`` (a row not judged counts as inconclusive)."""
    return {s: sum(v.status == s for v in verdicts) for s in vd.VERDICTS}


def tally_lines(verdicts: list[Verdict], protocol: str = "paper protocol") -> list[str]:
    """``Tally (<protocol>): reproduced: N, contradicted: N, equivalent: N, inconclusive: N``
    (:func:`tally`), and, when some rows could not be judged, a line saying how many of the
    inconclusive ones that is and why.

    Example:
        >>> v = Verdict("C1", "Fig. 10a", "c", "t", "reproduced", "")
        >>> gap = v._replace(status="inconclusive", missing="not measured")
        >>> for line in tally_lines([v, gap], "ours"):
        ...     print(line)
        Tally (ours): reproduced: 1, contradicted: 0, equivalent: 0, inconclusive: 1
        Not judged (ours), counted as inconclusive: not measured: 1
    """
    counts = tally(verdicts)
    lines = [f"Tally ({protocol}): " + ", ".join(f"{s}: {counts[s]}" for s in vd.VERDICTS)]
    missing = [f"{s}: {n}" for s in _MISSING if (n := sum(v.missing == s for v in verdicts))]
    if missing:
        lines.append(f"Not judged ({protocol}), counted as inconclusive: " + ", ".join(missing))
    return lines


def _cell(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2g}"


def _shown(v: Verdict) -> str:
    """The result cell: the verdict (bold when reproduced), and why a row was not judged."""
    if v.missing:
        return f"{v.status} ({v.missing})"
    return f"**{v.status}**" if v.status == vd.REPRODUCED else v.status


def _notes() -> list[str]:
    lines = ["", "Values are per seed: mean ± 95% CI (Student t); a difference carries its "
             "Welch 95% interval; p is Holm-adjusted over the decided rows. Decision rules:", ""]
    lines += [f"- {r}" for r in RULES]
    lines += ["", "| quantity | equivalence margin |", "|---|---|"]
    lines += [f"| {k} | {m.text()} |" for k, m in MARGINS.items()]
    lines += ["", "Not testable with these runs:", ""]
    return lines + [f"- {u}" for u in UNTESTED]


def claims_markdown(verdicts: list[Verdict], protocol: str = "paper protocol") -> str:
    """The claims table of ``protocol``: the tally (:func:`tally_lines`), a row per verdict
    (result, Holm-adjusted p, stability, numbers), the decision rules, the margins and the
    untested claims."""
    lines = tally_lines(verdicts, protocol)
    lines += ["", "| id | figure | claim (Section 6.3) | test | result | p (Holm) | stability "
              "| numbers |", "|---|---|---|---|---|---|---|---|"]
    for v in verdicts:
        lines.append(f"| {v.id} | {v.figure} | {v.claim} | {v.test} | {_shown(v)} | "
                     f"{_cell(v.p)} | {_cell(v.stability)} | {v.numbers.replace('|', '/')} |")
    return "\n".join(lines + _notes()) + "\n"


def claims_side_by_side(verdicts_by_protocol: dict[str, list[Verdict]]) -> str:
    """One table of the claims under several protocols (``{protocol: evaluate_claims(...)}``):
    a row per claim, a (verdict, stability) column pair per protocol (``-`` where a protocol
    lacks the row); then each protocol's tally lines (:func:`tally_lines`)."""
    protocols = list(verdicts_by_protocol)
    by_id = {p: {v.id: v for v in vs} for p, vs in verdicts_by_protocol.items()}
    rows: dict[str, Verdict] = {}
    for vs in verdicts_by_protocol.values():
        for v in vs:
            rows.setdefault(v.id, v)
    head = "| id | claim (Section 6.3) | " + " | ".join(f"{p}: verdict | {p}: stability"
                                                     for p in protocols) + " |"
    lines = [head, "|---|---|" + "---|---|" * len(protocols)]
    for cid, first in rows.items():
        cells = []
        for p in protocols:
            v = by_id[p].get(cid)
            cells += ["-", "-"] if v is None else [_shown(v), _cell(v.stability)]
        lines.append(f"| {cid} | {first.claim} | " + " | ".join(cells) + " |")
    lines.append("")
    for p in protocols:
        lines += tally_lines(verdicts_by_protocol[p], p)
    return "\n".join(lines) + "\n"
