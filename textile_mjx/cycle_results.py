"""The whole cycle's result (``cycle.json``) from the stages' records: each stage's pass rate
over the cycles that reached it, its least clearance (and MuJoCo's, replayed), the first
cycles' paths; a seed's summary line and the printed summary. :mod:`textile_mjx.cycle` runs
the stages."""

from __future__ import annotations

import numpy as np

__all__ = ["PATHS_KEPT", "SCHEMA", "STAGES", "native_clearance", "seed_summary", "summarise",
           "summary"]

#: Version of the result's layout (``cycle.json``).
SCHEMA = 1
#: The cycle's stages in order.
STAGES = ("segment_1", "grasp", "segment_2", "place", "segment_3")


#: Cycles whose TCP paths :func:`evaluate_cycle` keeps (for the report's figure).
PATHS_KEPT = 6


def _kept(out: dict, n: int, key: str) -> list:
    """``key`` of every stage of the first cycles (the valid configurations only)."""
    kept = []
    for i in range(min(n, PATHS_KEPT)):
        per = {}
        for name in STAGES:
            x = np.asarray(out[name][key])[i]
            if "valid" in out[name]:
                x = x[np.asarray(out[name]["valid"])[i]]
            per[name] = x
        kept.append(per)
    return kept


def _paths(out: dict, n: int) -> list:
    """The TCP paths of the first cycles: per cycle, per stage, a list of [x, y, z] [m]."""
    return [{name: np.round(x, 4).tolist() for name, x in per.items()}
            for per in _kept(out, n, "tcp")]


def native_clearance(cell, out: dict, n: int) -> dict:
    """MuJoCo's least clearance [m] per stage over the first cycles' configurations: each
    replayed by :func:`textile_mjx.evaluate.native_clearance` (``held`` where the spool is, its
    ring geoms moved to the grasp site). The counterpart of each stage's ``d_min``."""
    import mujoco

    from textile_mjx.evaluate.replay import native_clearance as native

    data = mujoco.MjData(cell.model)
    qs, held, spool = (_kept(out, n, k) for k in ("qs", "held", "spool"))
    return {name: float(min(native(cell, q, s, data, 1.0, held=bool(h))
                            for per_q, per_h, per_s in zip(qs, held, spool, strict=True)
                            for q, h, s in zip(per_q[name], per_h[name], per_s[name],
                                               strict=True)))
            for name in STAGES}


def summarise(out: dict, envs, b, c, detail: bool = True) -> dict:
    """The cycle's result (see :func:`textile_mjx.cycle.evaluate_cycle`) from the stages'
    records ``out`` of ``len(b)`` cycles; ``detail``: also the first cycles' TCP paths and
    their native MuJoCo replay (where ``out`` holds them)."""
    n = len(b)
    alive = np.ones(n, bool)
    stages, steps = {}, np.zeros(n)
    for name in STAGES:
        rec = out[name]
        ok = np.asarray(rec["ok"]).astype(bool).reshape(n)
        reached = alive.copy()
        entry = {"reached": float(reached.mean()),
                 "passed": float(ok[reached].mean()) if reached.any() else 0.0,
                 "d_min": float(np.min(np.asarray(rec["d_min"]).reshape(n)[reached]))
                 if reached.any() else None}
        st = np.broadcast_to(np.asarray(rec["steps"]), (n,)).astype(float)
        steps += st
        if name.startswith("segment"):
            entry["collision"] = float(np.asarray(rec["collision"])[reached].mean()) \
                if reached.any() else 0.0
            sel = reached & ok
            entry["steps"] = float(st[sel].mean()) if sel.any() else None
            entry["path_length"] = float(np.asarray(rec["path_length"])[sel].mean()) \
                if sel.any() else None
            entry["f"] = np.asarray(rec["f"])[sel].mean(axis=0).tolist() if sel.any() else None
        stages[name] = entry
        alive &= ok
    dt = envs[0].cfg.control_dt
    return {
        "schema": SCHEMA,
        "episodes": n,
        "cycle_success": float(alive.mean()),
        "cycle_time_s": float((steps[alive] * dt).mean()) if alive.any() else None,
        "stages": stages,
        "grasp_offset": float(np.max(np.asarray(out["grasp_offset"]))),
        "per_cycle_success": alive.tolist(),
        "B": b.tolist(), "C": c.tolist(),
        "paths": (_paths(out, n) if detail and all("tcp" in out[name] for name in STAGES)
                  else []),
        "native_clearance": (native_clearance(envs[0].cell, out, n) if detail and
                             all("qs" in out[name] for name in STAGES) else None),
    }


def seed_summary(result: dict, seed_index: int) -> dict:
    """One seed's line of a multi-seed cycle: complete cycles, their time, and per stage the
    pass rate over the cycles that reached it and the least clearance."""
    return {"seed_index": seed_index, "cycle_success": result["cycle_success"],
            "cycle_time_s": result["cycle_time_s"],
            "stages": {name: {k: s[k] for k in ("reached", "passed", "d_min")}
                       for name, s in result["stages"].items()}}


def summary(result: dict) -> str:
    """A few lines: each stage's pass rate and clearance, and the whole cycle's."""
    lines = [f"cycle over {result['episodes']} held-out (B, C) pairs: "
             f"{result['cycle_success']:.2f} complete"
             + (f", {result['cycle_time_s']:.1f} s each" if result["cycle_time_s"] else "")]
    for name, s in result["stages"].items():
        d = "-" if s["d_min"] is None else f"{1000 * s['d_min']:.0f} mm"
        lines.append(f"  {name:10s} reached {s['reached']:.2f}  passed {s['passed']:.2f}  "
                     f"min clearance {d}")
    if "seeds" in result:
        lines[0] += f" (seed {result['seed_index']})"
        for r in result["seeds"]:
            d = [r["stages"][name]["d_min"] for name in r["stages"]]
            lines.append(f"  seed {r['seed_index']}: {r['cycle_success']:.2f} complete; min "
                         "clearance per stage " + " / ".join(
                             "-" if x is None else f"{1000 * x:.0f}" for x in d) + " mm")
    return "\n".join(lines)
