"""Keeping the best policy of a run (``run.keep_best``): the evaluations during training roll out
on validation spools (:func:`textile_mjx.agents.evaluation.validation_targets`, a draw of their
own seed) instead of the held-out ones, and each seed keeps the policy params of its best
evaluation, ranked by success, then return (the earliest of equals).
:func:`textile_mjx.train.run` saves that policy and evaluates it once on the held-out spools,
which took no part in the choice, and writes ``selection.json``: which update each seed kept,
its validation and held-out evaluations. ``run.track_best`` does the same but saves and judges
the last policy, the kept one's held-out evaluation reported in ``selection.json`` beside it
(``judged: last``). The kept params go into every checkpoint, so a resumed run keeps the same.
Without evaluations (``run.eval_episodes = 0``) there is nothing to choose by: the last policy
is saved. Why: BENCHMARKS.md, "Why DDPG falls back".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from textile_mjx.agents import evaluation

__all__ = ["Kept", "checkpoint", "from_checkpoint"]


class Kept(NamedTuple):
    """Per seed, the policy of the best validation evaluation so far: its params (the policy
    pytree, seeds first, on the host), success, return and update (0: none yet), (seeds,) each.

    Example:
        >>> import numpy as np
        >>> k = Kept.start({"w": np.zeros((2, 3))})  # two seeds
        >>> k = k.offer(4, {"w": np.ones((2, 3))}, {"success": [1, 0], "return": [5, 2]})
        >>> k = k.offer(8, {"w": np.full((2, 3), 2.0)}, {"success": [1, 0.5], "return": [4, 1]})
        >>> k.update.tolist(), k.params["w"][:, 0].tolist()
        ([4, 8], [1.0, 2.0])
    """

    params: Any
    success: np.ndarray
    ret: np.ndarray
    update: np.ndarray

    @classmethod
    def start(cls, params) -> Kept:
        n = jax.tree_util.tree_leaves(params)[0].shape[0]
        return cls(params, np.full(n, -np.inf, np.float32), np.full(n, -np.inf, np.float32),
                   np.zeros(n, np.int32))

    def offer(self, update: int, params, ev: dict) -> Kept:
        """Keep, for each seed whose evaluation ``ev`` (success and return over seeds) beats its
        kept one (more success, or as much and more return), ``params`` of ``update``."""
        s = np.asarray(ev["success"], np.float32)
        r = np.asarray(ev["return"], np.float32)
        better = (s > self.success) | ((s == self.success) & (r > self.ret))

        def pick(new, old):
            mask = better.reshape((-1,) + (1,) * (np.ndim(new) - 1))
            return np.where(mask, np.asarray(new), np.asarray(old))

        return Kept(jax.tree_util.tree_map(pick, params, self.params),
                    np.where(better, s, self.success), np.where(better, r, self.ret),
                    np.where(better, np.int32(update), self.update))

    def on_device_of(self, like):
        """The kept params placed as ``like`` (the live policy params) are, so that a compiled
        program takes them without compiling again."""
        return jax.tree_util.tree_map(lambda x, y: jax.device_put(x, y.sharding), self.params,
                                      like)

    def write(self, run_dir: Path, steps_per_update: int, held_out: dict,
              judged: str = "kept") -> None:
        """``run_dir/selection.json``: the kept update, env steps and validation success and
        return per seed, ``held_out``, the kept policies' held-out evaluation, and ``judged``:
        which policy the run saved and judged (``kept``: these, ``run.keep_best``; ``last``:
        the last ones, ``run.track_best``)."""
        doc = {"judged": judged, "validation_seed": evaluation.VALIDATION_SEED,
               "held_out_seed": evaluation.EVAL_SEED,
               "update_per_seed": self.update.tolist(),
               "env_steps_per_seed": (self.update * steps_per_update).tolist(),
               "validation_success_per_seed": self.success.tolist(),
               "validation_return_per_seed": self.ret.tolist(), "held_out": held_out}
        (Path(run_dir) / "selection.json").write_text(json.dumps(doc, indent=2) + "\n")

    def summary(self, updates: int) -> str:
        """One line for the run's summary."""
        return (f"  kept policies (selection.json): updates "
                f"{', '.join(map(str, self.update.tolist()))} of {updates}, validation success "
                f"{', '.join(f'{x:.2f}' for x in self.success.tolist())}")


def checkpoint(state, kept: Kept | None):
    """What a checkpoint holds: the training state, with the kept policies when there are."""
    return state if kept is None else {"state": state, "best": kept._asdict()}


def from_checkpoint(saved, kept: Kept | None):
    """``(state, kept)`` from what :func:`checkpoint` wrote (``kept`` None: the state alone)."""
    if kept is None:
        return saved, None
    return saved["state"], Kept(**jax.device_get(saved["best"]))
