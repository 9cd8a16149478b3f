"""Values as plain JSON types, for every summary and report the package writes."""

from __future__ import annotations

import math

import numpy as np


def jsonable(value):
    """`value` with numpy scalars and arrays turned into Python ones, tuples into lists, mapping
    keys into strings and non-finite floats into None (JSON has no NaN or infinity)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value
