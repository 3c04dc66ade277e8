"""Shared by the evaluation modules: eval.json constants, metric names, errors, JSON numbers."""

from __future__ import annotations

import numpy as np

SCHEMA_VERSION = 1
EVAL_FILE = "eval.json"
DEFAULT_EPISODES = 100
DEFAULT_RESOLUTION = 0.005  # [rad] largest joint motion between natively checked configurations

#: Obstacles that ``min_clearance_obstacles`` leaves out: the arm's own pedestal (link 1 turns on
#: it at a fixed 0.09 m) and the spool (the target: the fingers stop 2-3 cm above it at B).
CLEARANCE_EXCLUDE = ("pedestal", "spool")

#: Unit (or meaning) of every per-episode metric in ``eval.json``.
METRIC_UNITS = {
    "success": "fraction", "collision": "fraction", "at_limit": "fraction",
    "timeout": "fraction", "steps": "steps", "bad_actions": "steps", "return": "-",
    "path_length": "m", "f1": "s", "duration": "s", "control_time": "s",
    "joint_speed": "rad/s", "joint_speed_mean": "rad/s (J1..J6)",
    "joint_speed_max": "rad/s (J1..J6)", "joint_speed_limit_ratio": "-",
    "f2": "rad", "f3": "-", "f4": "m^2", "min_clearance": "m",
    "min_clearance_obstacles": "m", "stability": "-",
    "native_collision": "fraction",
}

#: Path metrics that also get a ``<name>_success`` mean over successful episodes only.
SUCCESS_METRICS = ("steps", "return", "path_length", "f1", "duration", "control_time",
                   "joint_speed", "joint_speed_mean", "joint_speed_max",
                   "joint_speed_limit_ratio", "f2", "f3", "f4", "min_clearance",
                   "min_clearance_obstacles", "stability")

_FLAGS = ("success", "collision", "at_limit", "timeout")
_PATH_KEYS = ("path_length", "f1", "duration", "control_time", "joint_speed",
              "joint_speed_mean", "joint_speed_max", "joint_speed_limit_ratio", "f2", "f3", "f4",
              "min_clearance", "min_clearance_obstacles", "stability")


class EvaluationError(Exception):
    """Base class of the errors of :mod:`textile_mjx.evaluate`."""


class EvaluationInputError(EvaluationError, ValueError):
    """A bad argument: episode count, path shape, speed fraction, seed or episode index."""


class NonFiniteError(EvaluationError, ValueError):
    """A rollout or a metric came out NaN or infinite (named with the episodes concerned)."""


class RunNotFoundError(EvaluationError, FileNotFoundError):
    """The run directory (or its ``eval.json``) does not exist."""


class PolicyNotFoundError(EvaluationError, FileNotFoundError):
    """The run directory holds no saved policy (``policy/experiment.json``)."""


def _number(x) -> float:
    """A finite Python float with the shortest text that gives the same float32 back."""
    return float(str(np.float32(x)))


def _json_value(x):
    a = np.asarray(x)
    if a.ndim == 0:
        return _number(a)
    return [_json_value(v) for v in a]

