"""The steady disturbance estimated in flight: a Kalman filter on the ego's odometry and the inputs
flown (docs/math.md, "Wind and disturbance estimated in flight").

Every level's model carries the velocity as v' = f(u, attitude) - D v + d (world frame): f the
acceleration the inputs flown produce, D the vehicle's linear drag (1/s), d (m/s^2) what the model
does not explain. In steady air d = D w_air + b, w_air the wind (m/s) and b a vehicle bias (a
thrust or attitude offset). The filter appends d to the velocity as a random walk, state
s = (v, d) (6,) world frame, and updates it from each odometry's velocity and its covariance:

- f, by level: torque and attitude, (T / m) R(phi, theta, psi) e3 - g e3 with T = m g + u[0] the
  thrust flown (N) and the odometry's attitude (interpolated between the two odometries that
  bound a command; the attitude's covariance enters as noise on f); acceleration, the level's
  a' = (a_c - a) / tau_a integrated from the commands flown (started from the first odometry's
  attitude, core.levels.level_state).
- prediction between odometries, per command held: v+ = e v + g (f + d), e = exp(-D h),
  g = (1 - e) / D (h when D = 0), d+ = d; process noise of white accelerations on v
  (`velocity_noise`) and the random walk of d (`disturbance_noise`), drag neglected in the noise
  (exact to O(D h)).
- update: z = v measured, H = [I 0], Joseph form.

**Wind and bias are not separable from odometry**: both enter v' as one constant acceleration.
The wind is read as w_air = D^-1 (d_hat - b), which assumes the vehicle's bias b is the centre of
its vehicle file's disturbance (identified beforehand, in calm air or averaged over wind
directions) and that everything else d holds is wind. A thrust bias therefore reads as vertical
wind (0.1 m/s^2 of thrust error is 0.5 m/s at D_z = 0.2), and an axis without drag observes no
wind at all (NaN there).

What the next plan uses (`WindEstimator.disturbance_set`): once converged (at least
`min_updates` updates, and the largest standard deviation of d at most `converged_sigma`), the
vehicle file's W centred at d_hat, its shape grown by the estimate's covariance at W's quantile,
E(d_hat, Q_w + k^2 P_d), k^2 = chi2_3(W's quantile, or `quantile`); before that (about the first
second), the vehicle file's W as it is and a wind of zero for the trim, and the status says so:
widening W by the prior (1.7 m/s^2 at its 0.99 quantile) asks the ancillary feedback for more
than the control bound has, so every first plan would be refused; the wind is then not in W,
a stated limit (docs/limits.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import envelope_problem, heading_rotation
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx
from reach_ca.core.tubes.tracks import EgoEstimate

__all__ = ["WindSettings", "WindEstimate", "WindEstimator", "WIND_STATUSES", "airspeed_trim",
           "trim_within"]

# no_odometry: nothing yet; no_commands: odometry but no input flown known, so nothing can be
# predicted (the filter holds its prior); converging: updating, not yet trusted; converged.
WIND_STATUSES = ("no_odometry", "no_commands", "converging", "converged")


def _triple(value, name: str) -> np.ndarray:
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (3,)))
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InvalidInput(f"{name}: expected one number or three (x, y, z) > 0, got {value!r}")
    return arr


@dataclass(frozen=True)
class WindSettings:
    """The estimator's tuning. disturbance_noise ((m/s^2)/sqrt(s)): the random walk of d, so the
    standard deviation of its change over T seconds is disturbance_noise sqrt(T) (0.05: a steady
    wind, tracked over several seconds). velocity_noise ((m/s^2)/sqrt(s)): white acceleration
    noise on v', what the model misses from one odometry to the next (gusts, the motor lag).
    prior_sigma ((3,) m/s^2): the standard deviation of d about the vehicle's bias before any
    update (0.5: at its 0.99 quantile, 1.7 m/s^2 or 4 m/s of wind at a drag of 0.4 1/s, per axis;
    a larger prior converges more slowly from a calm start). quantile: the probability mass of the chi-square
    ellipsoid of P_d that widens W (3 degrees of freedom). min_updates and converged_sigma (m/s^2):
    converged after at least that many updates with every standard deviation of d at most that.
    max_gap (s): an odometry later than this after the previous one restarts the filter (its
    prediction over the gap would rest on inputs that long out of date). center_step (m/s^2): at
    the acceleration level the bound's centre follows -d_hat (WindInputs.follow_wind) once d_hat
    has moved this far, per axis, from the offset applied, so estimation noise moves nothing (and
    renews no commitment)."""

    disturbance_noise: float = 0.05
    velocity_noise: float = 0.1
    prior_sigma: tuple = (0.5, 0.5, 0.5)
    quantile: float = 0.99
    min_updates: int = 10
    converged_sigma: float = 0.15
    max_gap: float = 1.0
    center_step: float = 0.25

    def __post_init__(self):
        for name in ("disturbance_noise", "velocity_noise", "converged_sigma", "max_gap", "center_step"):
            as_positive(getattr(self, name), f"wind.{name}")
        object.__setattr__(self, "prior_sigma", tuple(float(x) for x in _triple(self.prior_sigma, "wind.prior_sigma")))
        if not 0.0 < float(self.quantile) < 1.0:
            raise InvalidInput(f"wind.quantile: expected a probability in (0, 1), got {self.quantile!r}")
        if int(self.min_updates) < 1:
            raise InvalidInput(f"wind.min_updates: expected an integer >= 1, got {self.min_updates!r}")

    @property
    def scale2(self) -> float:
        """k^2 = chi2_3(quantile): E(d_hat, k^2 P_d) holds d with that probability."""
        return float(chi2.ppf(self.quantile, 3))


@dataclass(frozen=True, eq=False)
class WindEstimate:
    """What the filter holds after an update. stamp (s): the odometry's. disturbance (3,) m/s^2:
    d_hat, world frame; covariance (3, 3) (m/s^2)^2: P_d. wind (3,) m/s: w_air = D^-1 (d_hat - b),
    world, NaN on an axis without drag; wind_covariance (3, 3) (m/s)^2 (NaN alike). status: one of
    WIND_STATUSES; message: one line saying why. updates: odometries taken since the (re)start.
    nis: the last innovation's normalised square (chi-square with 3 degrees of freedom when the
    filter is consistent; NaN before the first update)."""

    stamp: float
    disturbance: np.ndarray
    covariance: np.ndarray
    wind: np.ndarray
    wind_covariance: np.ndarray
    status: str
    message: str
    updates: int = 0
    nis: float = float("nan")

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def sigma(self) -> np.ndarray:
        """(3,) m/s^2: the standard deviations of d."""
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))


@dataclass
class _Filter:
    """The filter's working state: s = (v, d) (6,), P (6, 6), the stamp and attitude (phi, theta,
    psi) and its covariance (2, 2) of the last odometry, the acceleration level's a (3,)."""

    stamp: float
    s: np.ndarray
    p: np.ndarray
    attitude: np.ndarray
    attitude_cov: np.ndarray
    accel: np.ndarray
    updates: int = 0
    nis: float = float("nan")
    commands: list = field(default_factory=list)


class WindEstimator:
    """See the module docstring. `record_command(stamp, u)` each input flown (the level's units,
    held from `stamp` s on), `update(estimate)` each ego odometry (EgoEstimate); `estimate` is the
    newest WindEstimate, `disturbance_set()` the W for the next plan, `air_wind()` the wind the
    trim holds airspeed against."""

    def __init__(self, vehicle: Vehicle, settings: WindSettings = WindSettings()):
        if not isinstance(vehicle, Vehicle):
            raise InvalidInput(f"WindEstimator: expected a Vehicle, got {type(vehicle).__name__}")
        self.vehicle, self.settings = vehicle, settings
        self.drag = np.asarray(vehicle.drag, dtype=float)
        self._f: _Filter | None = None
        self._pending: list = []        # commands recorded before the first odometry
        self.estimate = self._report(float("nan"), "no_odometry", "no ego odometry yet")

    # -- inputs ------------------------------------------------------------------------------
    def record_command(self, stamp: float, u) -> None:
        """The input `u` (3,) (the level's units: thrust from hover N and two more) flown from
        `stamp` (s) on, until the next one."""
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or not np.isfinite(stamp):
            raise InvalidInput(f"record_command: expected a finite stamp (s) and three finite inputs, got "
                               f"{stamp!r}, {u.tolist()}")
        cmds = self._pending if self._f is None else self._f.commands
        if cmds and stamp < cmds[-1][0]:
            raise InvalidInput(f"record_command: stamp {stamp} s is before the previous command's {cmds[-1][0]} s")
        if cmds and np.array_equal(cmds[-1][1], u):
            return                  # the same input held on: nothing new to integrate
        cmds.append((float(stamp), u))

    def update(self, estimate: EgoEstimate) -> WindEstimate:
        """Take one ego odometry: predict from the previous one with the inputs flown, then update
        with its velocity. An odometry not newer than the previous one is ignored."""
        f = self._f
        if f is not None and estimate.stamp <= f.stamp:
            return self.estimate
        if f is None or estimate.stamp - f.stamp > self.settings.max_gap:
            why = "" if f is None else f"odometry gap of {estimate.stamp - f.stamp:.2f} s: filter restarted; "
            self._start(estimate, [] if f is None else f.commands)
            return self._set_report(why)
        known = bool(f.commands) and f.commands[0][0] <= f.stamp + 1e-9
        if not known:
            self._start(estimate, f.commands)
            return self._set_report()
        with np.errstate(over="ignore", invalid="ignore"):      # checked just below
            self._predict(estimate)
            self._correct(estimate)
        if not (np.all(np.isfinite(self._f.s)) and np.all(np.isfinite(self._f.p))):
            self._start(estimate, self._f.commands)     # e.g. an attitude with the thrust axis level
            return self._set_report("non-finite numbers in the update: filter restarted; ")
        return self._set_report()

    # -- outputs -----------------------------------------------------------------------------
    def disturbance_set(self) -> Disturbance:
        """W (world frame) for the next plan: E(d_hat, Q_w + k^2 P_d) once converged; before that
        the vehicle file's as it is (the module docstring says why)."""
        w = self.vehicle.disturbance
        if not self.estimate.converged:
            return w
        # The estimate's error and the vehicle file's unexplained part are independent errors of
        # the same acceleration: their covariances add, and W keeps its quantile with the chi-square
        # scale of that quantile (a Minkowski outer sum would add the two tails' radii, each at its
        # own quantile, and asked the feedback for more than a fleet's bound has).
        q = self.settings.quantile if w.quantile is None else w.quantile
        k2 = float(chi2.ppf(q, 3))
        return Disturbance(self.estimate.disturbance, w.shape + k2 * self.estimate.covariance, q)

    def air_wind(self) -> np.ndarray:
        """(3,) m/s world: the wind the trim holds airspeed against: the estimate's once
        converged (zero on an axis without drag), zero before."""
        if not self.estimate.converged:
            return np.zeros(3)
        return np.nan_to_num(self.estimate.wind, nan=0.0)

    # -- the filter --------------------------------------------------------------------------
    def _start(self, estimate: EgoEstimate, commands: list) -> None:
        """(Re)start at `estimate`: v measured, d at the vehicle's bias with the prior."""
        s = np.concatenate([estimate.state[3:6], self.vehicle.disturbance.center])
        p = np.zeros((6, 6))
        p[0:3, 0:3] = estimate.covariance[3:6, 3:6]
        p[3:6, 3:6] = np.diag(np.square(self.settings.prior_sigma))
        # keep the command in force at the odometry and every later one
        cmds = self._pending + list(commands)
        self._pending = []
        older = [c for c in cmds if c[0] <= estimate.stamp + 1e-9]
        cmds = older[-1:] + [c for c in cmds if c[0] > estimate.stamp + 1e-9]
        self._f = _Filter(estimate.stamp, s, p, self._attitude(estimate), estimate.covariance[6:8, 6:8].copy(),
                          self._accel_of(estimate), 0, float("nan"), cmds)

    def _attitude(self, estimate: EgoEstimate) -> np.ndarray:
        return np.array([estimate.state[6], estimate.state[7], estimate.yaw])

    def _accel_of(self, estimate: EgoEstimate) -> np.ndarray:
        """The thrust acceleration a (3,) m/s^2 holding height at the estimate's attitude (the
        acceleration level's state, core.levels.level_state)."""
        b = rotation_from_euler_zyx(*self._attitude(estimate))[:, 2]
        g = self.vehicle.g
        return g * b / max(b[2], 0.1) - np.array([0.0, 0.0, g])     # tilted past 84 deg: bounded

    def _segments(self, t0: float, t1: float) -> list:
        """[(start, end, u)] of the commands held over [t0, t1]; the filter keeps the last one."""
        cmds = self._f.commands
        out = []
        for i, (t, u) in enumerate(cmds):
            end = cmds[i + 1][0] if i + 1 < len(cmds) else t1
            lo, hi = max(t, t0), min(end, t1)
            if hi > lo:
                out.append((lo, hi, u))
        later = [c for c in cmds if c[0] > t1 + 1e-12]
        self._f.commands = [c for c in cmds if c[0] <= t1 + 1e-12][-1:] + later
        return out

    def _predict(self, estimate: EgoEstimate) -> None:
        f = self._f
        t0, t1 = f.stamp, estimate.stamp
        att1 = self._attitude(estimate)
        att_cov = 0.5 * (f.attitude_cov + estimate.covariance[6:8, 6:8])
        a = self.settings.velocity_noise ** 2
        q = self.settings.disturbance_noise ** 2
        for lo, hi, u in self._segments(t0, t1):
            h = hi - lo
            mid = (0.5 * (lo + hi) - t0) / (t1 - t0)
            acc, jac = self._acceleration(u, f.attitude + mid * _wrapped(att1 - f.attitude), h)
            e = np.exp(-self.drag * h)
            g = np.where(self.drag > 0, (1.0 - e) / np.where(self.drag > 0, self.drag, 1.0), h)
            tr = np.eye(6)
            tr[0:3, 0:3] = np.diag(e)
            tr[0:3, 3:6] = np.diag(g)
            f.s = tr @ f.s
            f.s[0:3] += g * acc
            noise = np.zeros((6, 6))
            noise[0:3, 0:3] = (a * h + q * h**3 / 3.0) * np.eye(3) + (g[:, None] * jac) @ att_cov @ (g[:, None] * jac).T
            noise[0:3, 3:6] = noise[3:6, 0:3] = q * h**2 / 2.0 * np.eye(3)
            noise[3:6, 3:6] = q * h * np.eye(3)
            f.p = tr @ f.p @ tr.T + noise
        f.attitude, f.attitude_cov = att1, estimate.covariance[6:8, 6:8].copy()

    def _acceleration(self, u: np.ndarray, attitude: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """f (3,) m/s^2 over one held command of h s, and its Jacobian (3, 2) in (phi, theta)."""
        v = self.vehicle
        if v.input_level == "acceleration":
            tau = np.asarray(v.inner_loop.accel_tau)
            k = np.exp(-h / tau)
            a0 = self._f.accel
            self._f.accel = u + (a0 - u) * k
            # the mean of a over the hold, what v integrates (drag over h neglected, O(D h))
            return u + (a0 - u) * tau * (1.0 - k) / h, np.zeros((3, 2))
        thrust = v.hover_thrust + u[0]
        rot = rotation_from_euler_zyx(*attitude)
        eps = 1e-6
        jac = np.stack([(rotation_from_euler_zyx(*(attitude + eps * np.eye(3)[i]))[:, 2] - rot[:, 2]) / eps
                        for i in range(2)], -1) * (thrust / v.mass)
        return (thrust / v.mass) * rot[:, 2] - np.array([0.0, 0.0, v.g]), jac

    def _correct(self, estimate: EgoEstimate) -> None:
        f = self._f
        r = estimate.covariance[3:6, 3:6]
        innov = estimate.state[3:6] - f.s[0:3]
        s_cov = f.p[0:3, 0:3] + r
        gain = np.linalg.solve(s_cov, f.p[0:3, :]).T          # P H' S^-1 (S symmetric)
        f.nis = float(innov @ np.linalg.solve(s_cov, innov))
        f.s = f.s + gain @ innov
        ikh = np.eye(6)
        ikh[:, 0:3] -= gain
        f.p = ikh @ f.p @ ikh.T + gain @ r @ gain.T
        f.p = 0.5 * (f.p + f.p.T)
        f.stamp = estimate.stamp
        f.updates += 1

    def _set_report(self, why: str = "") -> WindEstimate:
        f, st = self._f, self.settings
        sigma = float(np.sqrt(np.max(np.diag(f.p[3:6, 3:6]))))
        if f.updates == 0:
            status, msg = "no_commands", "waiting for the inputs flown: nothing to predict the velocity from"
        elif f.updates < st.min_updates or sigma > st.converged_sigma:
            status = "converging"
            msg = (f"{f.updates} update(s) (converged from {st.min_updates}), largest sigma of d {sigma:.3f} "
                   f"m/s^2 (converged at {st.converged_sigma})")
        else:
            status, msg = "converged", f"{f.updates} updates, largest sigma of d {sigma:.3f} m/s^2"
        self.estimate = self._report(f.stamp, status, why + msg)
        return self.estimate

    def _report(self, stamp: float, status: str, message: str) -> WindEstimate:
        f = self._f
        d = self.vehicle.disturbance.center.copy() if f is None else f.s[3:6].copy()
        pd = np.diag(np.square(self.settings.prior_sigma)) if f is None else f.p[3:6, 3:6].copy()
        inv = np.where(self.drag > 0, 1.0 / np.where(self.drag > 0, self.drag, 1.0), np.nan)
        wind = inv * (d - self.vehicle.disturbance.center)
        return WindEstimate(stamp, d, pd, wind, inv[:, None] * pd * inv[None, :], status, message,
                            0 if f is None else f.updates, float("nan") if f is None else f.nis)


def airspeed_trim(velocity, wind, psi: float, resolution: float) -> np.ndarray:
    """The attitude level's operating point (3,) m/s (heading frame of yaw psi rad) that holds
    airspeed: the air velocity v - w_air along the heading, and the wind's cross-heading part
    -w_air (what the vehicle must fly against to hold its course), each rounded to `resolution`
    m/s; no vertical part. velocity and wind (3,) m/s, world. With no wind this is
    core.levels.trim_point of the ground speed along the heading."""
    rot = heading_rotation(psi).T
    w = rot @ np.asarray(wind, dtype=float)
    forward = float(rot[0] @ np.asarray(velocity, dtype=float)) - w[0]
    return np.array([np.round(forward / resolution) * resolution, np.round(-w[1] / resolution) * resolution, 0.0]) + 0.0


def trim_within(vehicle: Vehicle, bound: tuple, velocity, wind, psi: float, resolution: float
                ) -> tuple[np.ndarray, str]:
    """The attitude level's operating point (3,) m/s (heading frame) for the bound (center,
    semi_axes) and why it is not the airspeed trim ('' when it is). The airspeed trim first; when
    that bound leaves the vehicle's tilt or thrust limits (core.levels.envelope_problem: the
    cross-wind roll adds to the cruise pitch, a strong headwind asks for more pitch), the fastest
    forward airspeed below it, in steps of `resolution`, whose bound fits with the cross-wind part
    kept (slower, but on its line: dropping that part let the wind carry the vehicle 26 m sideways
    in a 5 m/s head- and crosswind); then, without it, the fastest forward airspeed between the
    airspeed's and the ground speed's. When none fits, the airspeed trim (the bound then refuses
    it with the reason, as without wind)."""
    full = airspeed_trim(velocity, wind, psi, resolution)
    center, semi = bound
    problem = envelope_problem(vehicle, center, semi, full)
    if not problem:
        return full, ""
    ground = airspeed_trim(velocity, np.zeros(3), psi, resolution)[0]
    step = resolution if full[0] >= ground else -resolution
    speeds = np.arange(full[0], ground + 0.5 * step, -step) if full[0] != ground else np.array([full[0]])
    slower = np.arange(full[0], -0.5 * resolution, -resolution) if full[0] > 0 else np.array([full[0]])
    for cross, candidates in ((full[1:], slower), (np.zeros(2), speeds)):
        for speed in candidates:
            tv = np.array([float(speed), *cross]) + 0.0
            if not envelope_problem(vehicle, center, semi, tv):
                what = "the fastest forward airspeed that fits" + (", the cross wind trimmed" if np.any(cross)
                                                                   else ", no cross wind")
                return tv, (f"airspeed trim {full.tolist()} m/s refused ({problem}); trimmed for {what}, "
                            f"{tv.tolist()} m/s")
    return full, ""


def _wrapped(angles: np.ndarray) -> np.ndarray:
    """Angle differences (rad) wrapped into [-pi, pi)."""
    return (np.asarray(angles) + np.pi) % (2.0 * np.pi) - np.pi
