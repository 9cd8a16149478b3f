"""The ancillary feedback of rigid tube MPC (docs/math.md, "Disturbances and ancillary feedback").

The avoider designs the sets U_k for a nominal z' = A z + B v + E w_hat; the vehicle flies
u = v + K (x - z), so the error e = x - z obeys e' = (A + B K) e + E (w - w_hat), e(0) = 0, and
stays in the bounded set Ee(t) when A + B K is stable. K is the LQR gain of the level's model
(continuous Riccati equation), in the normalised inputs nu = L^-1 (u - c) (L L' = Mbar), so one
effort weight means the same share of the bound on every input:

    minimise int (x' Q x + r nu' nu) dt,   Q = diag(per state: position, velocity, attitude, rate)

The attitude level's constant state `one` is neither controllable nor weighted: K's column for it
is zero. `FeedbackSettings` holds the mode and the weights; `feedback_gain` the gain.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_continuous_are

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import bias_index, design_disturbance, disturbance_input
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.tubes.disturbance_term import TubeDisturbance

__all__ = ["FeedbackSettings", "FEEDBACK_MODES", "feedback_gain", "tube_disturbance", "frame_disturbance"]

FEEDBACK_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class FeedbackSettings:
    """mode: 'auto' (feedback when W is not the point 0), 'on', 'off' (open loop: the tube carries
    W's full open-loop spread). Weights of the LQR's state cost: position (1/m^2), velocity
    (s^2/m^2), attitude (1/rad^2: the torque and attitude levels' roll and pitch, the acceleration
    level's a as g times a tilt), rate (s^2/rad^2), and effort (on the normalised input, 1 = all
    of Ubar). The defaults put the closed loop's position bandwidth near 1 rad/s for the small
    quadrotor (a 0.5 m/s^2 disturbance then costs about 0.8 m of tube) while the feedback uses
    about a quarter of the bound; a larger position weight narrows the tube and spends more."""

    mode: str = "auto"
    position_weight: float = 1.0
    velocity_weight: float = 1.0
    attitude_weight: float = 0.0
    rate_weight: float = 0.0
    effort_weight: float = 1.0

    def __post_init__(self):
        if self.mode not in FEEDBACK_MODES:
            raise InvalidInput(f"feedback.mode: expected one of {FEEDBACK_MODES}, got {self.mode!r}")
        for name in ("position_weight", "velocity_weight", "attitude_weight", "rate_weight"):
            as_positive(getattr(self, name), f"feedback.{name}", allow_zero=True)
        as_positive(self.effort_weight, "feedback.effort_weight")
        if self.position_weight <= 0:
            raise InvalidInput("feedback.position_weight: expected > 0 (without it the position error is not "
                               "held and the error set grows without bound)")

    def active(self, disturbance_is_zero: bool) -> bool:
        return self.mode == "on" or (self.mode == "auto" and not disturbance_is_zero)


_WEIGHT_OF = {"px": "position", "py": "position", "pz": "position", "vx": "velocity", "vy": "velocity",
              "vz": "velocity", "phi": "attitude", "theta": "attitude", "ax": "attitude", "ay": "attitude",
              "az": "attitude", "p": "rate", "q": "rate", "phi_rate": "rate", "theta_rate": "rate"}


def feedback_gain(model: LinearModel, ubar_shape: np.ndarray, settings: FeedbackSettings = FeedbackSettings()
                  ) -> np.ndarray:
    """K (m, n) in the model's input units per state unit (module docstring); A + B K is stable."""
    return _gain(model, np.asarray(ubar_shape, dtype=float).tobytes(), np.asarray(ubar_shape).shape, settings)


@lru_cache(maxsize=128)
def _gain(model: LinearModel, shape_bytes: bytes, shape_dims: tuple, settings: FeedbackSettings) -> np.ndarray:
    mbar = np.frombuffer(shape_bytes).reshape(shape_dims)
    lfac = np.linalg.cholesky(mbar)
    keep = [i for i in range(model.n) if i != bias_index(model)]
    a, b = model.A[np.ix_(keep, keep)], model.B[keep] @ lfac
    g2 = 9.81 ** 2
    w = []
    for i in keep:
        kind = _WEIGHT_OF.get(model.state_names[i], "attitude")
        value = getattr(settings, f"{kind}_weight")
        w.append(value / g2 if model.state_names[i] in ("ax", "ay", "az") else value)
    # A tiny weight on every state keeps the Riccati equation's detectability condition whatever
    # zero weights the settings give (the position chain makes the states observable anyway).
    q = np.diag(np.maximum(np.asarray(w, dtype=float), 1e-9))
    r = settings.effort_weight * np.eye(model.m)
    try:
        p = solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InvalidInput(f"feedback: no LQR gain for model {model.name!r} ({exc}); expected a stabilisable model") from exc
    k_norm = -np.linalg.solve(r, b.T @ p)                                   # normalised inputs per state
    k = np.zeros((model.m, model.n))
    k[:, keep] = lfac @ k_norm
    if np.max(np.linalg.eigvals(a + b @ k_norm).real) >= 0:
        raise InvalidInput(f"feedback: the LQR closed loop of model {model.name!r} is not stable")
    k.setflags(write=False)
    return k


def tube_disturbance(model: LinearModel, ubar_shape: np.ndarray, center, shape,
                     settings: FeedbackSettings = FeedbackSettings()) -> TubeDisturbance | None:
    """The tube's disturbance for W = E(center (3,), shape (3, 3)) in the design frame: None when W
    is the point 0 and the feedback is not asked for ('on'); with the feedback when `settings`
    says so (module docstring)."""
    c, q = np.asarray(center, dtype=float), np.asarray(shape, dtype=float)
    zero = not np.any(c) and not np.any(q)
    on = settings.active(zero)
    if zero and not on:
        return None
    return TubeDisturbance(disturbance_input(model), c, q, feedback_gain(model, ubar_shape, settings) if on else None)


def frame_disturbance(model: LinearModel, ubar_shape: np.ndarray, disturbance: Disturbance, psi: float,
                      settings: FeedbackSettings = FeedbackSettings()) -> TubeDisturbance | None:
    """`tube_disturbance` for W given in world axes (core.dynamics.disturbance), seen in the design
    frame of yaw psi (rad)."""
    w = design_disturbance(disturbance, psi)
    return tube_disturbance(model, ubar_shape, w.center, w.shape, settings)
