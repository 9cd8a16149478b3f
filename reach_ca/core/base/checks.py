"""Coercion and validation of arrays at the core's boundary.

Every function raises InvalidInput with the name of the value, what was wrong and what was
expected, and returns a new float64 array (never a view of the caller's data).
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.base.errors import InvalidInput

__all__ = ["as_vector", "as_matrix", "as_psd", "as_positive", "mapping_for"]


def as_vector(value, name: str, dim: int | None = None) -> np.ndarray:
    """A finite 1-D float array, of length `dim` when given."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: expected a vector of numbers, got {value!r}") from exc
    if arr.ndim != 1:
        raise InvalidInput(f"{name}: expected a 1-D vector, got shape {arr.shape}")
    if dim is not None and arr.shape[0] != dim:
        raise InvalidInput(f"{name}: expected length {dim}, got length {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name}: expected finite numbers, got {arr.tolist()}")
    return arr


def as_matrix(value, name: str, shape: tuple[int | None, int | None] = (None, None)) -> np.ndarray:
    """A finite 2-D float array; each entry of `shape` that is not None is enforced."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: expected a matrix of numbers, got {value!r}") from exc
    if arr.ndim != 2:
        raise InvalidInput(f"{name}: expected a 2-D matrix, got shape {arr.shape}")
    for axis, want in enumerate(shape):
        if want is not None and arr.shape[axis] != want:
            raise InvalidInput(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name}: expected finite numbers, got non-finite entries")
    return arr


def as_psd(value, name: str, dim: int | None = None, rtol: float = 1e-9) -> np.ndarray:
    """A symmetric positive semidefinite matrix, symmetrised exactly.

    Asymmetry above 1e3 rtol relative to the largest entry, or an eigenvalue below
    -1e3 rtol (largest eigenvalue), is rejected (1e-6 by default: well above rounding in
    covariance arithmetic, well below any real modelling error).
    """
    arr = as_matrix(value, name, (dim, dim))
    if arr.shape[0] != arr.shape[1]:
        raise InvalidInput(f"{name}: expected a square matrix, got shape {arr.shape}")
    scale = max(float(np.max(np.abs(arr))), 1e-300)
    asym = float(np.max(np.abs(arr - arr.T)))
    if asym > rtol * scale * 1e3:
        raise InvalidInput(f"{name}: expected a symmetric matrix, largest |M - M'| entry is {asym:.3g}")
    sym = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(sym)
    if eig[0] < -rtol * max(eig[-1], 0.0) * 1e3 - 1e-300:
        raise InvalidInput(
            f"{name}: expected a positive semidefinite matrix, smallest eigenvalue is {eig[0]:.3g}"
        )
    return sym


def as_positive(value, name: str, allow_zero: bool = False) -> float:
    """A finite positive float (or non-negative with allow_zero)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: expected a number, got {value!r}") from exc
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInput(f"{name}: expected a finite number {bound}, got {value!r}")
    return x


def mapping_for(cls, data, where: str, extra: tuple = ()) -> dict:
    """A copy of the mapping `data` (None: empty) whose keys are fields of the dataclass `cls`
    (or in `extra`); InvalidInput names the unknown keys and the expected ones."""
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InvalidInput(f"{where}: expected a mapping, got {data!r}")
    check_keys(data, set(cls.__dataclass_fields__) | set(extra), where)
    return dict(data)


def check_keys(data, allowed, where: str) -> None:
    """Refuse keys of the mapping `data` outside `allowed` (a typo must not pass silently):
    InvalidInput names the unknown keys and the expected ones."""
    unknown = set(data) - set(allowed)
    if unknown:
        raise InvalidInput(f"{where}: unknown keys {sorted(unknown)} (expected some of {sorted(allowed)})")
