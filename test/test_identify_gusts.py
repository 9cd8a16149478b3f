"""Identification in gusts: a closed-loop flight with known parameters, the wind pushing through
the drag with first-order Gauss-Markov gusts and a velocity loop that knows nothing of it. Least
squares on the increments is biased there (the velocity and thrust answer the gust); the filter
error method recovers the drag and the thrust scale."""

from __future__ import annotations

import numpy as np
import pytest

from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx
from reach_ca.core.identify.fit import fit_translation
from reach_ca.core.identify.identify import IdentifyOptions, identify
from reach_ca.core.identify.series import LogStreams, Stream, align, segments

TRUTH = {"tau": (0.18, 0.26), "gain": (0.85, 0.95), "drag": (0.35, 0.5, 0.25), "wind": (2.0, -1.0, 0.0), "mass": 1.3}
GUSTS = {"sigma": (2.5, 2.5, 1.0), "corr": (20.0, 10.0, 2.0)}


def _gusts(rng, n: int, dt: float) -> np.ndarray:
    """First-order Gauss-Markov gusts (n, 3) m/s, stationary, exact at dt."""
    sigma, a = np.array(GUSTS["sigma"]), np.exp(-dt / np.array(GUSTS["corr"]))
    out = np.zeros((n, 3))
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        out[i] = a * out[i - 1] + np.sqrt(1.0 - a * a) * sigma * rng.normal(size=3)
    return out


def _setpoint(v, target, yaw, drag, gain, g=9.81):
    """A velocity loop (1/s) with drag feed-forward on the ground speed: (roll, pitch) setpoints
    for the thrust direction of the acceleration it wants, and that acceleration."""
    acc = (target - v) + drag * v + np.array([0.0, 0.0, g])
    c, s = np.cos(yaw), np.sin(yaw)
    fh = np.array([c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1], acc[2]])
    tilt = np.array([np.arctan2(-fh[1], np.hypot(fh[0], fh[2])), np.arctan2(fh[0], fh[2])]) / gain
    return np.clip(tilt, -0.5, 0.5), acc


def gust_log(duration=150.0, rate=50.0, seed=0, ground=2.0, noise=0.02) -> LogStreams:
    """The flight: first-order loop per axis held per sample (exact), translation
    v' = T/m b - g e3 - D (v - wind - gust) by RK2 at 5 substeps, velocity targets every 4 s,
    setpoint steps every 0.2 s (0.04 rad) and thrust steps (5 %), yaw turning through +-180 deg."""
    rng = np.random.default_rng(seed)
    dt, n = 1.0 / rate, int(duration * rate)
    tau, k, drag = np.array(TRUTH["tau"]), np.array(TRUTH["gain"]), np.array(TRUTH["drag"])
    m, g, wind = TRUTH["mass"], 9.81, np.array(TRUTH["wind"])
    gust = _gusts(rng, n, dt)
    targets = np.repeat(np.column_stack([rng.uniform(-5, 5, (n // 200 + 1, 2)), rng.uniform(-1, 1, n // 200 + 1)]),
                        200, axis=0)[:n]
    kick = np.repeat(rng.normal(0.0, 0.04, (n // 10 + 1, 3)), 10, axis=0)[:n]
    yaw = np.angle(np.exp(1j * (0.2 * dt * np.arange(n) + 2.5)))
    att, sp, p, v, thrust = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    p[0, 2], att[:, 2], sp[:, 2] = 10.0, yaw, yaw
    a = np.exp(-dt / tau)
    for i in range(n - 1):
        tilt, acc = _setpoint(v[i], targets[i], yaw[i], drag, k)
        sp[i, :2] = tilt + kick[i, :2]
        thrust[i] = m * np.linalg.norm(acc) * (1.0 + 1.25 * kick[i, 2])
        b = rotation_from_euler_zyx(att[i:i + 1, 0], att[i:i + 1, 1], att[i:i + 1, 2])[0, :, 2]
        force, air = thrust[i] / m * b - [0.0, 0.0, g], wind + gust[i]
        x = np.concatenate([p[i], v[i]])

        def f(y, force=force, air=air):
            return np.concatenate([y[3:], force - drag * (y[3:] - air)])
        for _ in range(5):
            x = x + dt / 5 * f(x + dt / 10 * f(x))
        p[i + 1], v[i + 1] = x[:3], x[3:]
        att[i + 1, :2] = a * att[i, :2] + (1 - a) * k * sp[i, :2]
    sp[-1], thrust[-1] = sp[-2], thrust[-2]
    t = ground + dt * np.arange(n)
    pre = dt * np.arange(int(ground * rate))
    local = np.column_stack([p + rng.normal(0, noise, p.shape), v + rng.normal(0, noise, v.shape), np.ones((n, 2))])
    still = np.column_stack([np.tile(p[0], (len(pre), 1)), np.zeros((len(pre), 3)), np.ones((len(pre), 2))])
    times = np.concatenate([pre, t])
    return LogStreams(attitude=Stream(times, np.vstack([np.tile(att[0], (len(pre), 1)),
                                                        att + rng.normal(0, 0.002, att.shape)])),
                      setpoint=Stream(t, sp), thrust=Stream(t, thrust), local=Stream(times, np.vstack([still, local])),
                      landed=Stream(times, np.concatenate([np.ones(len(pre)), np.zeros(n)])), thrust_unit="N",
                      source="synthetic gusts")


@pytest.fixture(scope="module")
def series():
    return align(gust_log())


def test_least_squares_on_increments_is_biased_low_in_gusts(series):
    fit = fit_translation(series, segments(series, 3.0), method="least-squares")
    assert np.all(np.asarray(fit.drag) < 0.8 * np.asarray(TRUTH["drag"])), fit.drag


def test_the_filter_error_method_recovers_drag_and_thrust_scale_in_gusts(series):
    ident = identify([series], IdentifyOptions(min_airborne=20.0, translation="filter-error"))
    tr = ident.translation
    np.testing.assert_allclose(tr.drag, TRUTH["drag"], rtol=0.15)
    assert tr.thrust_scale == pytest.approx(1.0 / TRUTH["mass"], rel=0.05)
    np.testing.assert_allclose(tr.direction_gain, 1.0, rtol=0.05)
    for fit, tau in zip(ident.loops, TRUTH["tau"]):
        assert fit.tau == pytest.approx(tau, rel=0.10)
