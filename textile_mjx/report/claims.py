"""The claims of the paper's Section 6.3, each tested on the runs: reproduced or not, with the
numbers that decide it.

The per-seed quantities, the statuses and the decision rules each claim applies are in
:mod:`textile_mjx.report.rules`.
"""

from __future__ import annotations

from typing import NamedTuple

from textile_mjx.report.rules import (
    LEARNED,
    NOT_ENOUGH,
    NOT_MEASURED,
    NOT_REPRODUCED,
    REPRODUCED,
    RULES,
    SIMILAR_MARGIN,
    Claim,
    EvalMetric,
    Groups,
    at_least,
    compare,
    decreases,
    not_lower,
    similar,
    steps_to_learn,
    wider_band,
)
from textile_mjx.report.tables import display

__all__ = [
    "CLAIMS",
    "UNTESTED",
    "Verdict",
    "claims_markdown",
    "evaluate_claims",
]


class Verdict(NamedTuple):
    """A tested claim."""

    id: str
    figure: str
    claim: str
    test: str
    status: str
    numbers: str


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
    learn = steps_to_learn
    succ = EvalMetric("success")
    return [
        Claim("C1", "Fig. 10a", "PPO and EA-PPO both learn appropriate paths",
              f"held-out success rate, 95% CI lower end >= {LEARNED:g} for both",
              at_least(("ppo", "ea_ppo"), succ, LEARNED)),
        Claim("C2", "Fig. 10a", "PPO and EA-PPO converge to similar levels",
              f"held-out success rate similar (margin ±{SIMILAR_MARGIN:g}; the base and EA "
              "rewards are not on one scale, so the success rate stands in for the reward)",
              similar("ea_ppo", "ppo", succ, SIMILAR_MARGIN)),
        Claim("C3", "Fig. 10a", "EA-PPO converges more slowly than PPO",
              "env steps to 50% training success: EA-PPO > PPO", compare("ea_ppo", "ppo",
                                                                          learn, +1)),
        Claim("C4", "Fig. 10b", "SAC and EA-SAC perform similarly",
              f"held-out success rate similar (margin ±{SIMILAR_MARGIN:g})",
              similar("ea_sac", "sac", succ, SIMILAR_MARGIN)),
        Claim("C5", "Fig. 10b", "EA-SAC needs more steps to find suitable paths than SAC",
              "env steps to 50% training success: EA-SAC > SAC",
              compare("ea_sac", "sac", learn, +1)),
        Claim("C6", "Fig. 10c", "EA-DDPG spends longer exploring than DDPG",
              "env steps to 50% training success: EA-DDPG > DDPG",
              compare("ea_ddpg", "ddpg", learn, +1)),
        Claim("C7", "Fig. 10c", "EA-DDPG has a larger error band than DDPG",
              "mean across-seed std of the training success: EA-DDPG > DDPG",
              wider_band("ea_ddpg", "ddpg")),
        Claim("C8", "Fig. 10d", "TD3 converges faster than DDPG",
              "env steps to 50% training success: TD3 < DDPG",
              compare("td3", "ddpg", learn, -1)),
        Claim("C9", "Fig. 10d", "EA-TD3 converges faster than EA-DDPG",
              "env steps to 50% training success: EA-TD3 < EA-DDPG",
              compare("ea_td3", "ea_ddpg", learn, -1)),
        Claim("C10", "Fig. 10d", "EA-TD3 still needs more steps than TD3",
              "env steps to 50% training success: EA-TD3 > TD3",
              compare("ea_td3", "td3", learn, +1)),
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
                     "held-out joint_speed_success: EA-PPO not significantly below PPO",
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
