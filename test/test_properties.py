"""Properties of the core that must hold for every input (hypothesis).

- finite inputs give finite support values and tubes;
- a larger intruder covariance (PSD order) never gives a smaller intruder tube;
- a tube verified safe stays safe when the intruder's tube shrinks;
- a track older than the design's start is propagated forwards (never a negative time step) and
  its tube contains the tube of the same vehicle's fresher track.

Monotonicity is checked on support values, the sets' exact description; each claim follows from
the set algebra (stated in the test), not from the code.
"""

import dataclasses
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

import reach_ca
from reach_ca import (ControlSetDesigner, ControlTube, Ellipsoid, PredictionSettings, ReachTube, Track,
                      constant_velocity_model, load_scenario, predict, quadrotor_hover_model,
                      verify_separation)

ROOT = Path(__file__).resolve().parents[1]
HEAD_ON = ROOT / "config" / "scenarios" / "head_on.yaml"

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MEDIUM = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])

seeds = st.integers(0, 2**32 - 1)
exponents = st.floats(-6.0, 6.0)


def psd(rng, n, rank, scale):
    f = rng.normal(size=(n, rank)) * scale
    return f @ f.T


def unit(rng, k, n):
    u = rng.normal(size=(k, n))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def hover(rng):
    mass = 10 ** rng.uniform(-1.5, 1.5)
    return quadrotor_hover_model(mass, 10 ** rng.uniform(-5, 0, size=3), 9.81)


# ---------------------------------------------------------------------------------------------

@FAST
@given(seed=seeds, model_kind=st.sampled_from(["hover", "cv1", "cv3"]), steps=st.integers(1, 12),
       dt=st.floats(0.01, 1.0), x_exp=exponents, m0_exp=exponents, u_exp=exponents,
       l_exp=exponents, rank0=st.integers(0, 10), zero_alpha=st.booleans(),
       t_frac=st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0)))
def test_finite_inputs_give_finite_supports_and_tubes(seed, model_kind, steps, dt, x_exp, m0_exp,
                                                      u_exp, l_exp, rank0, zero_alpha, t_frac):
    rng = np.random.default_rng(seed)
    model = hover(rng) if model_kind == "hover" else constant_velocity_model(int(model_kind[2]))
    n, m = model.n, model.m
    initial = Ellipsoid(rng.normal(size=n) * 10**x_exp, psd(rng, n, min(rank0, n), 10**m0_exp))
    mbar = psd(rng, m, m, 10**u_exp) + 1e-3 * 10 ** (2 * u_exp) * np.eye(m)
    alpha = np.zeros(steps) if zero_alpha else rng.uniform(0.0, 1.0, size=steps)
    centers = rng.normal(size=(steps, m)) * 10**u_exp
    tube = ReachTube(model, initial, ControlTube(dt, centers, alpha, mbar), nodes=int(rng.integers(1, 9)))
    t = t_frac * steps * dt
    ls = np.vstack([np.zeros(n), unit(rng, 5, n) * 10**l_exp])
    values = tube.support(ls, t)
    assert np.all(np.isfinite(values))
    assert values[0] == 0.0                               # rho(0 | R) = 0
    assert np.all(values[1:] + tube.support(-ls[1:], t) >= -1e-9 * np.abs(values[1:]).max())  # width >= 0
    assert np.all(np.isfinite(tube.center(t)))
    pos = tube.set_at(t, rows=model.C)
    for arr in (pos.center, pos.shapes, pos.weights):
        assert np.all(np.isfinite(arr))
    assert np.all(np.isfinite(pos.support_point(unit(rng, 5, pos.dim))))


def test_support_does_not_overflow_when_the_value_is_representable():
    assert Ellipsoid(np.zeros(2), 1e200 * np.eye(2)).support(np.array([1e100, 0.0])) == pytest.approx(1e200)


# ---------------------------------------------------------------------------------------------
# Intruder tubes.

def prediction_settings():
    """Quadrotor predictions need a hover model and Ubar; cbar = 0 so the mean does not drift."""
    return PredictionSettings(hover_model=quadrotor_hover_model(0.5, [2.3e-3, 2.3e-3, 4e-3]),
                              control_bound=Ellipsoid(np.zeros(3), np.diag([0.1, 3e-5, 3e-5]) ** 2))


DT, STEPS = 0.25, 8


def design_times(rng, k):
    """The horizon's ends and k random times inside steps."""
    return np.r_[0.0, DT * STEPS, rng.uniform(0.0, DT * STEPS, size=k)]


def position_support(intr, ells, t):
    """rho(ell | intruder position set) at design time t (tube time t + offset)."""
    return intr.tube.support(ells @ intr.model.C, t + intr.offset)


@MEDIUM
@given(seed=seeds, model=st.sampled_from(["constant_velocity", "quadrotor"]),
       s_exp=st.floats(-4.0, 0.0), extra_rank=st.integers(1, 6), accel=st.floats(0.0, 0.5))
def test_larger_covariance_never_gives_a_smaller_tube(seed, model, s_exp, extra_rank, accel):
    """Sigma2 = Sigma1 + F F' >= Sigma1: Phi E(m, k^2 Sigma1) Phi' is inside Phi E(m, k^2 Sigma2) Phi'
    for every Phi, the rest of the tube is the same, so every support value is >=."""
    rng = np.random.default_rng(seed)
    sigma1 = psd(rng, 6, int(rng.integers(1, 7)), 10**s_exp)
    sigma2 = sigma1 + psd(rng, 6, extra_rank, 10**s_exp * rng.uniform(0.01, 1.0))
    p, v = rng.normal(size=3), rng.normal(size=3) * 0.5
    ps = prediction_settings()
    small = predict(Track("a", 0.0, p, v, sigma1, model, accel), 0.0, DT, STEPS, ps)
    large = predict(Track("a", 0.0, p, v, sigma2, model, accel), 0.0, DT, STEPS, ps)
    # and a larger acceleration bound (constant velocity; the quadrotor model ignores it) on top
    larger = predict(Track("a", 0.0, p, v, sigma2, model, accel * 1.5 + 0.01), 0.0, DT, STEPS, ps)
    ls = unit(rng, 20, small.model.n)
    for t in design_times(rng, 2):
        s1, s2, s3 = (x.tube.support(ls, t) for x in (small, large, larger))
        assert np.all(s2 >= s1 - 1e-10 * (1 + np.abs(s1)))
        assert np.all(s3 >= s2 - 1e-10 * (1 + np.abs(s2)))


@lru_cache(maxsize=1)
def head_on_design():
    scenario = load_scenario(HEAD_ON)
    report = reach_ca.design(scenario, nonlinear_samples=0, samples_per_step=4)
    base = verify_separation(report.ego_tube, list(report.intruders), scenario.settings.separation, 4)
    return scenario, report, base


@SLOW
@given(pos_shrink=st.floats(0.01, 1.0), vel_shrink=st.floats(0.01, 1.0), accel_shrink=st.floats(0.0, 1.0))
def test_safe_design_stays_safe_when_the_intruder_tube_shrinks(pos_shrink, vel_shrink, accel_shrink):
    """A smaller intruder set at every time can only be farther from the ego's: the verified
    margin at every sampled time is at least the original one."""
    scenario, report, base = head_on_design()
    assert report.status == "safe" and base.safe
    tr = scenario.tracks[0]
    d = np.r_[[pos_shrink] * 3, [vel_shrink] * 3]
    shrunk = Track(tr.track_id, tr.stamp, tr.position, tr.velocity, d[:, None] * tr.covariance * d[None, :],
                   tr.model, tr.accel_sigma * accel_shrink, tr.beta)
    intr = predict(shrunk, 0.0, scenario.settings.dt, scenario.settings.steps, scenario.prediction_settings())
    rep = verify_separation(report.ego_tube, [intr], scenario.settings.separation, 4)
    np.testing.assert_allclose(rep.times, base.times)
    assert np.all(rep.margins >= base.margins - 1e-9)
    assert rep.safe and rep.worst_margin >= base.worst_margin - 1e-9


@SLOW
@given(dy=st.floats(-0.8, 0.8), dz=st.floats(-0.3, 0.3), vy=st.floats(-0.1, 0.1),
       speed=st.floats(0.1, 0.4), mode=st.sampled_from(["fixed", "refine"]))
def test_refinement_never_lowers_the_objective_and_the_plan_is_verified(dy, dz, vy, speed, mode):
    """Head-on variants: every refinement solve keeps the previous solution feasible, so the
    objective history never drops (to solver tolerance); at every row time the independent
    verifier finds at least the planned margin."""
    scenario, _, _ = head_on_design()
    tr = scenario.tracks[0]
    moved = Track(tr.track_id, tr.stamp, tr.position + np.array([0.0, dy, dz]),
                  np.array([-speed, vy, 0.0]), tr.covariance, tr.model, tr.accel_sigma, tr.beta)
    intr = predict(moved, 0.0, scenario.settings.dt, scenario.settings.steps, scenario.prediction_settings())
    settings = dataclasses.replace(scenario.settings, directions=mode)
    designer = ControlSetDesigner(scenario.model, scenario.control_bound, settings)
    d = designer.design(scenario.ego_initial, [intr])
    hist = np.array(d.history)
    assert np.all(np.diff(hist) >= -1e-6 * np.maximum(1.0, np.abs(hist[:-1])))
    # Clarabel stops at a relative gap of 1e-8, and the designer takes a refined solution unless it
    # is lower by more than 1e-7 relative (below that the drop is solver noise): the same bound here.
    assert d.objective >= d.objective_fixed - 1e-7 * max(1.0, abs(d.objective_fixed))
    if mode == "fixed":
        assert len(hist) == 1
    ego = ReachTube(scenario.model, scenario.ego_initial, d.controls, settings.nodes)
    rep = verify_separation(ego, [intr], settings.separation, samples_per_step=2)
    times = designer.row_times()
    idx = np.array([int(np.argmin(np.abs(rep.times - t))) for t in times.ravel()]).reshape(times.shape)
    assert np.allclose(rep.times[idx], times)
    assert np.all(rep.margins[idx, 0] >= d.planned_margin[..., 0] - 1e-9)


@MEDIUM
@given(seed=seeds, model=st.sampled_from(["constant_velocity", "quadrotor"]), age=st.floats(0.0, 3.0),
       start=st.floats(-100.0, 100.0), accel=st.floats(0.0, 0.3))
def test_older_track_of_a_vehicle_at_rest_contains_the_fresh_one(seed, model, age, start, accel):
    """Same estimate, stamped `age` s earlier, vehicle at rest, diagonal covariance: the position
    variance along any ell grows with time (every state's effect on position is a polynomial in
    time with non-negative growth) and the input part integrates over a longer interval, so the
    old track's position tube contains the fresh one's at every design time."""
    rng = np.random.default_rng(seed)
    cov = np.diag(np.r_[rng.uniform(1e-4, 0.1, 3), rng.uniform(1e-5, 0.05, 3)] ** 2)
    p = rng.normal(size=3)
    ps = prediction_settings()
    fresh = predict(Track("a", start, p, np.zeros(3), cov, model, accel), start, DT, STEPS, ps)
    old = predict(Track("a", start - age, p, np.zeros(3), cov, model, accel), start, DT, STEPS, ps)
    assert fresh.offset == 0.0
    assert old.offset == pytest.approx(age, abs=1e-9) and old.offset >= 0.0
    ells = unit(rng, 30, 3)
    for t in design_times(rng, 2):
        young, aged = position_support(fresh, ells, t), position_support(old, ells, t)
        width = young - ells @ p
        assert np.all(aged >= young - 1e-9 * width)


@MEDIUM
@given(seed=seeds, age=st.floats(0.0, 3.0), accel=st.floats(0.0, 0.3), start=st.floats(-100.0, 100.0))
def test_older_track_contains_its_exact_propagation(seed, age, accel, start):
    """Constant-velocity model, any covariance and velocity: a track (m, Sigma) stamped `age` s
    ago, against the track of its noise-free propagation (Phi(age) m, Phi Sigma Phi') stamped now.
    R_old(t) = Phi(t) [Phi(age) X0 + W(age)] + W(t) contains R_young(t) = Phi(t) Phi(age) X0 + W(t)
    (0 is in W(age)), in the full state space. The old track's tube is read forwards by the age."""
    rng = np.random.default_rng(seed)
    cov = psd(rng, 6, 6, 0.05) + 1e-6 * np.eye(6)
    mean = rng.normal(size=6)
    phi = expm(constant_velocity_model(3).A * age)
    prop_mean, prop_cov = phi @ mean, phi @ cov @ phi.T
    ps = prediction_settings()
    old = predict(Track("a", start - age, mean[:3], mean[3:], cov, "constant_velocity", accel), start, DT, STEPS, ps)
    young = predict(Track("a", start, prop_mean[:3], prop_mean[3:], 0.5 * (prop_cov + prop_cov.T),
                          "constant_velocity", accel), start, DT, STEPS, ps)
    assert old.offset == pytest.approx(age, abs=1e-9)
    # the old tube at design time 0 is centred on the propagated mean: time ran forwards
    np.testing.assert_allclose(old.tube.center(old.offset), prop_mean, atol=1e-9 * (1 + np.abs(prop_mean).max()))
    ls = unit(rng, 30, 6)
    for t in design_times(rng, 2):
        a, y = old.tube.support(ls, t + old.offset), young.tube.support(ls, t)
        width = y - ls @ young.tube.center(t)
        assert np.all(a >= y - 1e-9 * (1 + width))
    # and the design-time stacked sets agree with the tube read at t + offset
    ks = np.arange(STEPS + 1)
    c, _, _ = old.stacked_sets(0.0, ks)
    want = np.stack([old.model.C @ old.tube.center(k * DT + old.offset) for k in ks])
    np.testing.assert_allclose(c, want, atol=1e-9 * (1 + np.abs(want).max()))


@FAST
@given(ahead=st.floats(0.0, 5.0), seed=seeds)
def test_track_from_the_future_is_read_now_never_backwards(ahead, seed):
    """A track stamped after the design's start (a clock ahead): offset 0, its mean at design
    time 0, and a tube covering exactly the horizon."""
    rng = np.random.default_rng(seed)
    p, v = rng.normal(size=3), rng.normal(size=3)
    cov = np.diag(rng.uniform(1e-3, 0.1, 6) ** 2)
    intr = predict(Track("a", 10.0 + ahead, p, v, cov), 10.0, DT, STEPS, prediction_settings())
    assert intr.offset == 0.0
    assert intr.tube.controls.dt == DT
    assert intr.tube.horizon >= STEPS * DT - 1e-12
    np.testing.assert_allclose(intr.tube.center(0.0), np.r_[p, v], atol=1e-12)
    np.testing.assert_allclose(intr.tube.center(1.0)[:3], p + v * 1.0, atol=1e-9)
