"""The ancillary feedback a tube assumes, applied by the controller that flies it (docs/math.md
section 15): u = v + K (x - z), z' = A z + B v + E w_hat from z(start) = z0, the estimate the tube
was designed from, in the tube's design frame.

`AncillaryFeedback` is that convention as a value (what a plan's tube carries, and what the
published control_set's feedback message carries, interface.feedback_msg); `FeedbackTracker`
integrates z with the set inputs v the controller flies (exact zero-order hold over each held
interval) and adds the correction to the command. The set input v stays inside U_k as the MPC
chose it (core.online.mpc); the correction is inside what the tightening left it (||L^-1 K e|| <=
beta_k) whenever the error is inside its set; when it is not (the model or the bound did not
hold), the correction is scaled back to beta_k, so the command stays inside Ubar, and the command
says so (source 'feedback_clipped'), never silently.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.online.mpc import MPCCommand
from reach_ca.core.tubes.disturbance_term import tightening

__all__ = ["AncillaryFeedback", "FeedbackTracker", "feedback_of_plan"]


@dataclass(frozen=True, eq=False)
class AncillaryFeedback:
    """start (s): the tube's time origin; yaw (rad): its design frame's; A (n, n), B (n, m), E (n, 3)
    the tube's model and disturbance input; w_hat (3,) m/s^2; gain K (m, n); z0 (n,) the nominal's
    start; dt (s) the tube's step; beta (N,) the tightening per step (normalised: a fraction of
    Ubar's size); ubar_center (m,) and ubar_shape (m, m) the bound Ubar = E(c, Mbar); state_names
    the tube model's (core.dynamics.levels: how an estimate becomes its state)."""

    start: float
    yaw: float
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    w_hat: np.ndarray
    gain: np.ndarray
    z0: np.ndarray
    dt: float
    beta: np.ndarray
    ubar_center: np.ndarray
    ubar_shape: np.ndarray
    state_names: tuple = ()

    def __post_init__(self):
        n, m = np.shape(self.B)
        want = {"A": (n, n), "E": (n, 3), "w_hat": (3,), "gain": (m, n), "z0": (n,), "ubar_center": (m,),
                "ubar_shape": (m, m)}
        for name, shape in want.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise InvalidInput(f"AncillaryFeedback.{name}: expected finite numbers of shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        beta = np.asarray(self.beta, dtype=float).reshape(-1)
        if not np.all((beta >= 0) & (beta < 1)):
            raise InvalidInput(f"AncillaryFeedback.beta: expected numbers in [0, 1), got {beta}")
        object.__setattr__(self, "beta", beta)

    @property
    def n(self) -> int:
        return self.A.shape[0]


def feedback_of_plan(plan, ubar, beta=None) -> AncillaryFeedback | None:
    """The feedback `plan`'s tube assumes (None: none, e.g. a calm vehicle or the fallback), its
    tightening `beta` (N,) when known (the designer's), else computed."""
    tube = plan.ego_tube
    td = None if tube is None else tube.disturbance
    if td is None or td.gain is None:
        return None
    ctl = tube.controls
    if beta is None or len(beta) != ctl.steps:
        beta = tightening(tube.model, td, ubar.shape, ctl.dt, ctl.steps, tube.nodes)
    return AncillaryFeedback(float(plan.start), float(plan.yaw), tube.model.A, tube.model.B, td.E, td.center, td.gain,
                             tube.initial.center, ctl.dt, beta, ubar.center, ubar.shape, tube.model.state_names)


class FeedbackTracker:
    """z of one AncillaryFeedback, moved on with the set inputs flown (module docstring)."""

    def __init__(self, feedback: AncillaryFeedback):
        self.feedback, self.z, self.t = feedback, feedback.z0.copy(), feedback.start
        self._maps: dict = {}
        self._lfac = np.linalg.cholesky(feedback.ubar_shape)

    def _map(self, h: float):
        key = round(h, 12)
        if key not in self._maps:
            f = self.feedback
            n, m = f.B.shape
            aug = np.zeros((n + m + 3,) * 2)
            aug[:n, :n], aug[:n, n:n + m], aug[:n, n + m:] = f.A, f.B, f.E
            big = expm(aug * h)
            if len(self._maps) > 16:
                self._maps.clear()
            self._maps[key] = (big[:n, :n], big[:n, n:n + m], big[:n, n + m:])
        return self._maps[key]

    def advance(self, t: float, v: np.ndarray) -> np.ndarray:
        """z at time t (s), the set input v (m,) held since the last call; returns z (n,)."""
        h = float(t) - self.t
        if h > 1e-12:
            phi, gb, ge = self._map(h)
            self.z = phi @ self.z + gb @ np.asarray(v, dtype=float) + ge @ self.feedback.w_hat
            self.t = float(t)
        return self.z

    def apply(self, command: MPCCommand, x: np.ndarray, now: float) -> MPCCommand:
        """`command` (its u the set input v, inside U_k) with the correction K (x - z) added, x (n,)
        the estimate as the tube's state (its design frame); z must be advanced to `now` first."""
        f = self.feedback
        corr = f.gain @ (np.asarray(x, dtype=float) - self.z)
        k = int(np.clip(np.floor((now - f.start) / f.dt + 1e-9), 0, len(f.beta) - 1))
        size = float(np.linalg.norm(np.linalg.solve(self._lfac, corr)))
        if size <= f.beta[k] + 1e-9:
            return replace(command, u=command.u + corr, reason=f"{command.reason}; feedback K (x - z) "
                                                                f"{size:.3f} of the bound (tightening {f.beta[k]:.3f})")
        scaled = corr * (f.beta[k] / size)
        return replace(command, u=command.u + scaled, source="feedback_clipped",
                       reason=f"{command.reason}; feedback K (x - z) {size:.3f} of the bound, beyond the tightening "
                              f"{f.beta[k]:.3f} (the error left its set): scaled back to it, inside Ubar")
