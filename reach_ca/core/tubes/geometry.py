"""The phase grid of a linear model (core.tubes.reach, docs/math.md section 4): for times
t_k = k dt + phase, k = 0..N, the transition matrices Phi(t_k), the mean effect of every completed
step and the Gauss-Legendre quadrature data of its input term, and the same for the step in
progress. Steps completed before t contribute terms that depend only on k - i, so a phase's
matrices are computed once (`grid_geometry`, cached by the model's numbers) and serve every k,
every direction and every update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel

__all__ = ["GridGeometry", "grid_geometry", "DEFAULT_NODES"]

DEFAULT_NODES = 8


@dataclass(frozen=True, eq=False)
class GridGeometry:
    """Transition data for times t_k = k dt + phase, k = 0..steps (s).

    phi (steps+1, n, n): Phi(t_k).  gain (steps, n, m): Phi(d dt + phase) Gamma, the mean effect of
    a step completed d steps before the current one.  node_gain (steps, nodes, n, m): Phi(tau) B at
    the quadrature nodes tau of [d dt + phase, (d+1) dt + phase], with weights node_weight (nodes,)
    (s).  partial_gain (n, m) = int_0^phase Phi B, and partial_node_gain (nodes, n, m) with
    partial_weight (nodes,): the step in progress at t_k (absent when phase = 0).
    """

    model: LinearModel
    dt: float
    steps: int
    phase: float
    phi: np.ndarray
    gain: np.ndarray
    node_gain: np.ndarray
    node_weight: np.ndarray
    partial_gain: np.ndarray
    partial_node_gain: np.ndarray
    partial_weight: np.ndarray


def _expm_batch(mats: np.ndarray) -> np.ndarray:
    return expm(mats)  # scipy's expm is batched over leading axes


def _transition(model: LinearModel, taus: np.ndarray) -> np.ndarray:
    return _expm_batch(model.A[None] * taus.reshape(-1, 1, 1)).reshape(taus.shape + (model.n, model.n))


def _input_gain(model: LinearModel, taus: np.ndarray) -> np.ndarray:
    n, m = model.n, model.m
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = model.A, model.B
    out = _expm_batch(aug[None] * taus.reshape(-1, 1, 1))[:, :n, n:]
    return out.reshape(taus.shape + (n, m))


_GEOMETRY_CACHE: dict = {}


def _build_geometry(model: LinearModel, dt: float, steps: int, phase: float, nodes: int) -> GridGeometry:
    # Semigroup: Phi(d dt + s) = Phi(dt)^d Phi(s), so N + 2 nodes + 3 exponentials serve every
    # time of the phase grid (the batched expm of all N nodes cost ~1 s for N = 20 here).
    x, w = np.polynomial.legendre.leggauss(nodes)
    unit = 0.5 * (x + 1.0)  # nodes on [0, 1]
    step_phi = _transition(model, np.array(dt))
    powers = [np.eye(model.n)]
    for _ in range(steps):
        powers.append(step_phi @ powers[-1])
    powers = np.stack(powers)                                        # Phi(k dt), k = 0..steps
    phi = powers @ _transition(model, np.array(phase))
    gamma = _input_gain(model, np.array(dt))
    gain = phi[:steps] @ gamma
    inner = _transition(model, unit * dt + phase) @ model.B            # (nodes, n, m)
    node_gain = np.einsum("dij,gjm->dgim", powers[:steps], inner)
    partial_gain = _input_gain(model, np.array(phase))
    partial_node_gain = _transition(model, unit * phase) @ model.B
    return GridGeometry(
        model, dt, steps, phase, phi, gain, node_gain, 0.5 * w * dt,
        partial_gain, partial_node_gain, 0.5 * w * phase,
    )


def grid_geometry(model: LinearModel, dt: float, steps: int, phase: float = 0.0,
                  nodes: int = DEFAULT_NODES) -> GridGeometry:
    """The GridGeometry of `model` for step `dt` (s), `steps` steps and a phase in [0, dt).

    Cached by the model's numbers (not its identity), so every designer, verifier and tube of the
    same vehicle shares one computation per (dt, steps, phase, nodes)."""
    if not (0.0 <= phase < dt):
        raise InvalidInput(f"grid_geometry: expected phase in [0, dt={dt}), got {phase}")
    key = (model.A.tobytes(), model.B.tobytes(), model.A.shape, model.B.shape, float(dt), int(steps),
           float(phase), int(nodes))
    geom = _GEOMETRY_CACHE.get(key)
    if geom is None:
        if len(_GEOMETRY_CACHE) > 512:
            _GEOMETRY_CACHE.clear()
        geom = _GEOMETRY_CACHE[key] = _build_geometry(model, float(dt), int(steps), float(phase), int(nodes))
    return geom
