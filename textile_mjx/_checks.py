"""Input checks shared at the package's boundaries (each module raises its own error class)."""

from __future__ import annotations

import math


def positive_number(name: str, value, error: type[Exception] = ValueError) -> float:
    """``value`` as a finite float > 0, else ``error`` naming ``name`` and the value given.

    >>> positive_number("dt", "0.5")
    0.5
    >>> positive_number("dt", -1)
    Traceback (most recent call last):
    ...
    ValueError: dt must be finite and > 0, got -1
    """
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise error(f"{name} must be a number > 0, got {value!r}") from err
    if not (math.isfinite(x) and x > 0):
        raise error(f"{name} must be finite and > 0, got {value!r}")
    return x
