"""The one check of a count: a whole number >= 1, an int or a numpy integer, never a bool (``True`` is
an int to Python).  The chip's sizes, readout counts and the calibration's reads share it."""

from __future__ import annotations

from typing import Any

import numpy as np


def is_count(value: Any) -> bool:
    """Whether ``value`` is a whole number >= 1 (an int or numpy integer, not a bool).

    :param value: anything.
    """
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= 1
