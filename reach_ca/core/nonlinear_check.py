"""The nonlinear check of a designed tube (docs/math.md section 8, paper Figs. 2-3).

Trajectories of the full 12-state quadrotor (Eq. 8) start on the boundary of the ego's initial
set and fly controls on the boundary of the designed sets U_k; at every sample time we measure how
far each position lies outside the linear tube's position set (0 when inside). The linear tube is
a statement about the linearised model, so this number is the modelling error the design carries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .directions import maximise_margin, unit_rows
from .models import Vehicle
from .quadrotor import from_hover_coordinates, hover_inputs, integrate
from .reach import ReachTube, _psd_sqrt

__all__ = ["NonlinearCheck", "check_nonlinear", "boundary_trajectories"]


@dataclass(frozen=True, eq=False)
class NonlinearCheck:
    """times (T,) s; positions (S, T, 3) m of S trajectories; excursion (S, T) m outside the tube
    (0 inside); max_excursion its maximum."""

    times: np.ndarray
    positions: np.ndarray
    excursion: np.ndarray

    @property
    def max_excursion(self) -> float:
        return float(self.excursion.max())


def _sphere(rng, count: int, dim: int) -> np.ndarray:
    return unit_rows(rng.normal(size=(count, dim)))


def boundary_trajectories(vehicle: Vehicle, tube: ReachTube, samples: int = 16, per_step: int = 4,
                          seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Nonlinear flights from the boundary of tube.initial with inputs on the boundary of each U_k.

    Half the samples hold one boundary direction of the unit ball for the whole flight (these
    reach the extremes of the tube), half draw a new one every step. Returns times (T,) s and
    positions (samples, T, 3) m, T = steps per_step + 1.
    """
    rng = np.random.default_rng(seed)
    ctl = tube.controls
    x0 = tube.initial.center + _sphere(rng, samples, tube.model.n) @ _psd_sqrt(tube.initial.shape).T
    state = np.stack([from_hover_coordinates(x).as_vector() for x in x0])
    lfac = _psd_sqrt(ctl.shape)
    held = _sphere(rng, samples, ctl.m)
    half = samples // 2
    h = ctl.dt / per_step
    times, pos = [0.0], [state[:, 0:3].copy()]
    for k in range(ctl.steps):
        w = held.copy()
        w[half:] = _sphere(rng, samples - half, ctl.m)
        u = ctl.centers[k] + ctl.a[k] * w @ lfac.T
        thrust, torque = hover_inputs(u, vehicle)
        for j in range(per_step):
            state = integrate(state, thrust, torque, h, vehicle, substeps=2)
            times.append(k * ctl.dt + (j + 1) * h)
            pos.append(state[:, 0:3].copy())
    return np.array(times), np.stack(pos, axis=1)


def check_nonlinear(vehicle: Vehicle, tube: ReachTube, samples: int = 16, per_step: int = 4,
                    seed: int = 0) -> NonlinearCheck:
    """Fly `boundary_trajectories` and measure their excursion outside the tube's position sets."""
    times, pos = boundary_trajectories(vehicle, tube, samples, per_step, seed)
    dt = tube.controls.dt
    exc = np.zeros(pos.shape[:2])
    for j in range(per_step):
        phase = j * dt / per_step
        idx = np.arange(j, len(times), per_step)
        ks = np.rint((times[idx] - phase) / dt).astype(int)
        c, q, w = tube.stacked_sets(phase, ks, tube.model.C)
        s_count, t_count = pos.shape[0], len(idx)
        # distance of x outside R: max over ell of ell'x - rho(ell | R) = -rho(ell | R - x)
        cc = (c[None] - pos[:, idx]).reshape(-1, 3)
        qq = np.broadcast_to(q[None], (s_count,) + q.shape).reshape((-1,) + q.shape[1:])
        ww = np.broadcast_to(w[None], (s_count,) + w.shape).reshape(-1, w.shape[1])
        start = unit_rows(-cc)[None]
        _, f = maximise_margin(cc, qq, ww, start)
        exc[:, idx] = np.maximum(f.reshape(s_count, t_count), 0.0)
    return NonlinearCheck(times, pos, exc)
