"""Cell layouts drawn per episode: other table obstacles, in other places, the spool clear.

Two small modules, imports pointing down:

    apply    a layout in the clearance model and in a MuJoCo model: :func:`clearance_model`
    sample   what a layout is, its ranges and the seeded draw: :func:`sample`

Example:
    >>> import jax
    >>> from textile_mjx import collision, layouts, scene
    >>> cm = collision.build(scene.load_scene())
    >>> cfg, table, n = layouts.LayoutConfig(), layouts.table(cm), len(layouts.slots(cm))
    >>> lay = layouts.sample(jax.random.PRNGKey(0), cfg, table, jax.numpy.array([0.75, -1.3]), n)
    >>> lay.center.shape, lay.active.dtype
    ((4, 3), dtype('bool'))
"""

from textile_mjx.layouts.apply import (
    SLOT_PATTERN,
    clearance_model,
    mujoco_model,
    paper_layout,
    slots,
    table,
)
from textile_mjx.layouts.sample import (
    PARK,
    Capsules,
    Layout,
    LayoutConfig,
    LayoutConfigError,
    Table,
    box_clearance,
    footprint_gap,
    sample,
)

__all__ = ["PARK", "SLOT_PATTERN", "Capsules", "Layout", "LayoutConfig", "LayoutConfigError",
           "Table", "box_clearance", "clearance_model", "footprint_gap", "mujoco_model",
           "paper_layout", "sample", "slots", "table"]
