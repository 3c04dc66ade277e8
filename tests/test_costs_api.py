"""The public contract of textile_mjx.costs: boundary errors, docstring examples, docs/costs.md."""

import doctest
import importlib
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import costs

Z = jnp.zeros
BAD_CALLS = {
    "v wrong length": lambda: costs.motion_time(Z((4, 3)), Z((4,))),
    "x not a path": lambda: costs.motion_time(Z((4,)), Z((3,))),
    "theta 5 joints": lambda: costs.energy(Z((4, 5))),
    "theta not a path": lambda: costs.energy(Z((6,))),
    "range theta": lambda: costs.range_cost(Z((3, 5)), -1.0, 1.0, 0.5),
    "range limits": lambda: costs.range_cost(Z((6,)), Z((5,)), 1.0, 0.5),
    "qvel joints": lambda: costs.velocity_cost(Z((2, 7)), 1.0),
    "amax joints": lambda: costs.acceleration_cost(Z((2, 6)), Z((2, 6))),
    "d_safe vector": lambda: costs.distance_cost(Z((3,)), Z((2,)), 0.01),
    "safety d_min": lambda: costs.safety(Z((4, 6)), 0.1, Z((3,)), -1, 1, 1, 1, 1, 0, 1, Z(4)),
    "safety w": lambda: costs.safety(Z((4, 6)), 0.1, Z((4,)), -1, 1, 1, 1, 1, 0, 1, Z(3)),
    "safety dt": lambda: costs.safety(Z((4, 6)), Z(2), Z((4,)), -1, 1, 1, 1, 1, 0, 1, Z(4)),
    "entropy scalar": lambda: costs.solution_entropy(Z(())),
    "entropy empty": lambda: costs.solution_entropy(Z((0,))),
    "entropy temperature": lambda: costs.solution_entropy(Z((3,)), Z((3,))),
    "objective f": lambda: costs.miego_objective(Z((3,)), 0.0, Z((5,))),
    "objective w": lambda: costs.miego_objective(Z((4,)), 0.0, Z((4,))),
    "objective f5": lambda: costs.miego_objective(Z((2, 4)), Z((3,)), Z((5,))),
    "stability shapes": lambda: costs.stability(Z((2, 6)), Z((3, 6)), 1.0, 0.0),
    "stability joints": lambda: costs.stability(Z((5,)), Z((5,)), 1.0, 0.0),
    "stability k": lambda: costs.stability(Z((2, 6)), Z((2, 6)), Z((3,)), 0.0),
    "reward shapes": lambda: costs.ea_reward(Z((3,)), Z((4,)), 0.1),
    "reward alpha": lambda: costs.ea_reward(Z((3,)), Z((3,)), Z((2,))),
    "path n": lambda: costs.path_costs(Z((4, 3)), 1.0, Z((5, 6)), 0.1, Z((4,)),
                                       costs.SafetyParams(-1.0, 1.0, 1.0, 1.0)),
    "step x": lambda: costs.step_costs(costs.empty_carry(3), Z((2,)), Z((6,)), 1.0, 0.1, 1.0,
                                       costs.SafetyParams(-1.0, 1.0, 1.0, 1.0)),
    "step d_min": lambda: costs.step_costs(costs.empty_carry(3), Z((3,)), Z((6,)), 1.0, 0.1,
                                           Z((2,)), costs.SafetyParams(-1.0, 1.0, 1.0, 1.0)),
}


@pytest.mark.parametrize("call", list(BAD_CALLS))
def test_bad_shapes_raise_value_error(call):
    with pytest.raises(ValueError, match="shape"):
        BAD_CALLS[call]()


def test_bad_shapes_raise_at_trace_time_under_jit():
    with pytest.raises(ValueError, match="v must have shape"):
        jax.jit(costs.motion_time)(Z((4, 3)), Z((2,)))
    with pytest.raises(ValueError, match="theta must have shape"):
        jax.vmap(costs.energy)(Z((2, 4, 5)))


@pytest.mark.parametrize("module", ["", ".objectives", ".safety", ".stability", ".path"])
def test_docstring_examples(module):
    mod = importlib.import_module("textile_mjx.costs" + module)
    result = doctest.testmod(mod, raise_on_error=False, report=True)
    assert result.failed == 0 and result.attempted > 0


def test_docs_costs_section_runs():
    root = pathlib.Path(__file__).resolve().parents[1]
    text = (root / "docs" / "costs.md").read_text()
    title = "## Using the costs from your own code"
    section = text[text.index(title):].split("\n## ")[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks
    namespace = {}
    exec(compile("\n".join(blocks), "readme", "exec"), namespace)
    assert np.all(np.isfinite(namespace["grad_theta"])) and namespace["F"].shape == (8,)
    assert np.isfinite(float(namespace["r"]))


def test_every_public_name_documents_equation_and_example():
    for name in costs.__all__:
        if name not in ("EXP_CAP", "N_JOINTS"):
            doc = getattr(costs, name).__doc__
            assert ">>>" in doc and "Eq" in doc, name
