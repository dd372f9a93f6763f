"""The two type tests every argument check in robonet uses (this module imports nothing of robonet).

``True`` is an ``int`` to Python, and a recipe's ``iterations: true`` or a call's ``budget=True``
is a mistake, not 1: both tests refuse booleans. NumPy's integer and floating scalars pass.
"""

from __future__ import annotations

import numbers
from typing import Any


def is_whole(value: Any) -> bool:
    """An integer (Python's or NumPy's), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A real number (an integer or a float, Python's or NumPy's), not a bool; NaN and inf included."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
