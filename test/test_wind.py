"""The in-flight disturbance estimator (core.online.wind) against flights of the simulated airframe.

- a steady wind: the estimate converges to D w within the stated tolerance and time, its wind
  reading to w, and the error lies inside the chi-square ellipsoid of P_d in the stated share
  (the filter's covariance is consistent with its error, and its innovations are chi-square);
- a vehicle bias with no wind: d converges to the bias, and the wind reads zero when the vehicle
  file knows the bias and bias / D when it does not (the two are not separable from odometry);
- before convergence the plan's W is the vehicle file's, and the status says so;
- the trim holds airspeed: airspeed_trim, and the avoider's operating point in a headwind;
- the headwind the avoider is not told of no longer blows the ego backwards (core loop).
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import chi2

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics import airframe
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import control_bound, envelope_problem, level_model, trim
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, to_hover_coordinates
from reach_ca.core.online.plan import AvoiderSettings
from reach_ca.core.online.receding import RecedingHorizonAvoider
from reach_ca.core.online.wind import WindEstimator, WindSettings, airspeed_trim, trim_within
from reach_ca.core.tubes.tracks import EgoEstimate

ROOT = Path(__file__).resolve().parents[1]
# The realistic scenarios' odometry: 0.1 m, 0.05 m/s, 1 deg of attitude, 0.02 rad/s.
SIGMA = np.array([0.1] * 3 + [0.05] * 3 + [0.0175] * 2 + [0.02] * 2)


def quad(level="attitude", disturbance=None) -> Vehicle:
    data = yaml.safe_load((ROOT / "config/vehicles/small_quad.yaml").read_text())
    data["input_level"] = level
    if disturbance is not None:
        data["disturbance"] = disturbance
    return Vehicle.from_dict(data)


def wander(level: str, t: float) -> np.ndarray:
    """Commands that move the vehicle about (the level's units)."""
    if level == "acceleration":
        return np.array([0.5 * np.sin(0.5 * t), 0.3 * np.cos(0.3 * t), 0.1 * np.sin(t)])
    return np.array([0.3 * np.sin(t), 0.1 * np.sin(0.7 * t), 0.2 + 0.1 * np.cos(0.4 * t)])


def fly(vehicle: Vehicle, wind, duration=20.0, seed=1, velocity=(5.0, 0.0, 0.0), yaw=0.3,
        told=lambda u: u, attitude_offset=0.0, estimator=None, settings=WindSettings(), avoider=None):
    """Fly the airframe in a steady `wind` (m/s) on wandering commands; odometry at 10 Hz with
    SIGMA's noise, commands at 20 Hz. `told(u)`: the input the estimator is told was flown;
    attitude_offset (rad): a roll error of the odometry. With `avoider`, its estimator, fed
    through the avoider's update_ego and record_command. Returns the estimator and its
    estimates [(t, WindEstimate)]."""
    rng = np.random.default_rng(seed)
    x = airframe.initial_state(vehicle, [0.0, 0.0, 20.0], velocity, yaw, wind)
    est = avoider.wind if avoider is not None else estimator or WindEstimator(vehicle, settings)
    feed = est.update if avoider is None else (lambda e: (avoider.update_ego(e), est.estimate)[1])
    record = est.record_command if avoider is None else avoider.record_command
    out, dt = [], 0.01
    for i in range(int(round(duration / dt)) + 1):
        t = i * dt
        if i % 10 == 0:
            h = to_hover_coordinates(x[:18]) + rng.normal(size=10) * SIGMA
            h[6] += attitude_offset
            psi = float(euler_zyx_from_rotation(x[6:15].reshape(3, 3))[2])
            out.append((t, feed(EgoEstimate(t, h, np.diag(SIGMA**2), psi))))
        u = wander(vehicle.input_level, t)
        if i % 5 == 0:
            record(t, told(u))
        x = airframe.step(vehicle, x, u, dt, yaw, wind, substeps=1)
    return est, out


def consistency(estimates, truth, after: float):
    """(share of updates after `after` s whose error d_hat - truth lies in the chi2_3(0.99)
    ellipsoid of P_d, mean normalised innovation squared)."""
    late = [e for t, e in estimates if t >= after]
    nees = np.array([(e.disturbance - truth) @ np.linalg.solve(e.covariance, e.disturbance - truth) for e in late])
    return float(np.mean(nees <= chi2.ppf(0.99, 3))), float(np.mean([e.nis for e in late]))


@pytest.mark.parametrize("level", ["attitude", "acceleration"])
def test_estimate_converges_to_a_steady_wind_with_a_consistent_covariance(level):
    v = quad(level)
    wind = np.array([-4.0, 2.0, 0.0])
    truth = np.asarray(v.drag) * wind                     # d = D w_air, no bias
    _, est = fly(v, wind)
    by_time = dict(est)
    # converged within 2 s (min_updates 10 at 10 Hz, and sigma below 0.15 m/s^2)
    assert by_time[2.0].converged and not est[0][1].converged
    # from 3 s on: d within 0.15 m/s^2 per axis, the horizontal wind within 0.4 m/s
    for t, e in est:
        if t >= 3.0:
            assert np.all(np.abs(e.disturbance - truth) <= 0.15), (t, e.disturbance, truth)
            assert np.all(np.abs(e.wind[:2] - wind[:2]) <= 0.4), (t, e.wind, wind)
    share, nis = consistency(est, truth, 3.0)
    assert share >= 0.99
    # innovations chi-square with 3 degrees of freedom: mean 3 for a consistent filter (here
    # somewhat less, the filter's white noise on v' is an upper bound of what the model misses)
    assert 1.5 <= nis <= 4.0


def test_a_bias_alone_is_estimated_and_read_as_wind_only_where_the_vehicle_file_does_not_know_it():
    # The odometry's roll reads 0.02 rad high: the thrust direction the estimator computes is
    # off by that much, an unexplained lateral acceleration d_y = g sin(0.02) (no wind at all).
    bias = np.array([0.0, 9.81 * np.sin(0.02), 0.0])
    for known, expected_wind in ((False, bias / 0.4), (True, np.zeros(3))):
        v = quad(disturbance={"bias": bias.tolist(), "bound": 0.1} if known else None)
        _, est = fly(v, np.zeros(3), duration=10.0, velocity=(0.0, 0.0, 0.0), attitude_offset=0.02)
        last = est[-1][1]
        assert last.converged
        assert np.allclose(last.disturbance, bias, atol=0.06), last.disturbance
        assert np.allclose(last.wind[:2], expected_wind[:2], atol=0.2), (known, last.wind)
        share, _ = consistency(est, bias, 3.0)
        assert share >= 0.99


def test_before_it_converges_the_plan_gets_the_vehicle_file_w():
    v = quad(disturbance={"bias": [0.1, 0.0, 0.0], "bound": 0.3})
    est = WindEstimator(v)
    assert est.estimate.status == "no_odometry"
    k2 = chi2.ppf(0.99, 3)
    prior = v.disturbance
    w = est.disturbance_set()
    assert np.allclose(w.center, [0.1, 0.0, 0.0]) and np.allclose(w.shape, prior.shape)
    assert np.all(est.air_wind() == 0.0)
    x = np.zeros(10)
    est.update(EgoEstimate(0.0, x, np.diag(SIGMA**2)))
    assert est.estimate.status == "no_commands"          # nothing flown known yet
    est.record_command(0.0, [0.0, 0.0, 0.0])
    est.update(EgoEstimate(0.1, x, np.diag(SIGMA**2)))
    assert est.estimate.status == "converging" and est.estimate.updates == 1
    assert "converged from 10" in est.estimate.message
    assert np.allclose(est.disturbance_set().shape, prior.shape)
    # converged: centred at d_hat, the estimate's covariance added at the estimator's quantile
    # (this vehicle file states none)
    est, _ = fly(v, np.array([3.0, 0.0, 0.0]), duration=5.0)
    e = est.estimate
    assert e.converged
    w = est.disturbance_set()
    assert np.allclose(w.center, e.disturbance) and np.allclose(w.shape, v.disturbance.shape + k2 * e.covariance)
    assert w.quantile == 0.99


def test_a_gap_in_the_odometry_restarts_the_filter_and_old_stamps_are_ignored():
    v = quad()
    est, _ = fly(v, np.array([-3.0, 0.0, 0.0]), duration=3.0)
    before = est.estimate
    assert before.converged
    assert est.update(EgoEstimate(before.stamp - 0.05, np.zeros(10), np.diag(SIGMA**2))) is before
    later = est.update(EgoEstimate(before.stamp + 2.0, np.zeros(10), np.diag(SIGMA**2)))
    assert later.status != "converged" and "gap of 2.00 s" in later.message


def test_bad_commands_and_settings_are_refused_with_what_was_expected():
    est = WindEstimator(quad())
    with pytest.raises(InvalidInput, match="three finite inputs"):
        est.record_command(0.0, [0.0, np.nan, 0.0])
    est.record_command(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(InvalidInput, match="before the previous command"):
        est.record_command(0.5, [0.0, 0.1, 0.0])
    with pytest.raises(InvalidInput, match="probability"):
        WindSettings(quantile=1.0)
    with pytest.raises(InvalidInput, match="prior_sigma"):
        WindSettings(prior_sigma=(1.0, -1.0, 1.0))


def test_airspeed_trim_holds_the_air_velocity_along_the_heading_and_the_cross_wind():
    assert np.allclose(airspeed_trim([5.0, 0.0, 0.0], [-4.0, 0.0, 0.0], 0.0, 1.0), [9.0, 0.0, 0.0])
    assert np.allclose(airspeed_trim([5.0, 0.0, 0.0], [0.0, 3.0, 0.0], 0.0, 1.0), [5.0, -3.0, 0.0])
    # heading along world y (psi = 90 deg): a wind from ahead is world -y
    assert np.allclose(airspeed_trim([0.0, 5.0, 0.0], [0.0, -4.0, 1.0], np.pi / 2, 1.0), [9.0, 0.0, 0.0])
    # no wind: the ground speed along the heading, as before
    assert np.allclose(airspeed_trim([4.8, 0.7, 0.3], np.zeros(3), 0.0, 1.0), [5.0, 0.0, 0.0])


def test_a_trim_whose_bound_leaves_the_tilt_limit_falls_back_to_one_that_fits_and_says_why():
    v = quad()
    bound = ((0.0, 0.0, 0.0), (3.0, 0.2094, 0.2094))         # +-12 deg about the trim, max_tilt 35 deg
    # 8 m/s in a 3 m/s crosswind: 18 deg of pitch and 7 deg of roll, each plus 12 deg, leave 35 deg.
    # The cross wind stays trimmed (the vehicle keeps its line) and the forward airspeed gives way.
    tv, note = trim_within(v, bound, [8.0, 0.0, 0.0], [0.0, 3.0, 0.0], 0.0, 1.0)
    assert tv[1] == -3.0 and tv[0] < 8.0 and "cross wind trimmed" in note and "max_tilt" in note
    assert not envelope_problem(v, *bound, tv) and envelope_problem(v, *bound, [tv[0] + 1.0, -3.0, 0.0])
    assert envelope_problem(v, *bound, [8.0, -3.0, 0.0])
    # 8 m/s into a 5 m/s headwind: 13 m/s of airspeed needs 28 deg of pitch; with the bound's 12 deg
    # of pitch and of roll its corner passes 35 deg. The fastest forward airspeed whose bound fits
    # is 9 m/s (20 deg: hypot(12, 32) = 34.3 deg), not the ground speed's 8
    tv, note = trim_within(v, bound, [8.0, 0.0, 0.0], [-5.0, 0.0, 0.0], 0.0, 1.0)
    assert np.allclose(tv, [9.0, 0.0, 0.0]) and "fastest forward airspeed" in note
    assert envelope_problem(v, *bound, [10.0, 0.0, 0.0])
    # within the limits: the airspeed trim itself, no note
    tv, note = trim_within(v, bound, [5.0, 0.0, 0.0], [-4.0, 0.0, 0.0], 0.0, 1.0)
    assert np.allclose(tv, [9.0, 0.0, 0.0]) and note == ""


def test_the_avoider_trims_for_airspeed_in_a_headwind_it_estimated():
    v = quad()
    settings = AvoiderSettings()
    bound = ((0.0, 0.0, 0.0), (3.0, 0.2094, 0.2094))
    wind = np.array([-4.0, 0.0, 0.0])
    avoider = RecedingHorizonAvoider.for_vehicle(v, *bound, settings, (5.0, 0.0, 0.0))
    fly(v, wind, duration=4.0, yaw=0.0, avoider=avoider)
    assert avoider.wind.estimate.converged
    plan = avoider.plan(avoider.ego.stamp)
    ground = avoider.ego.state[3:6]
    tv = np.array([np.round(ground[0] + 4.0), 0.0, 0.0])       # the airspeed: 4 m/s more than over ground
    assert avoider.model is level_model(v, tv)
    assert np.allclose(avoider.ubar.center, control_bound(v, *bound, tv).center)
    assert avoider.ubar.center[2] == pytest.approx(trim(v, tv).theta)       # tilted into the wind
    # the plan carries the W it was made with (the estimate's) and the estimate
    assert plan.wind is avoider.wind.estimate and plan.wind.converged
    assert isinstance(plan.disturbance, Disturbance)
    assert np.allclose(plan.disturbance.center, avoider.wind.estimate.disturbance)
    # told not to use it: the ground speed's trim and the vehicle file's W
    off = RecedingHorizonAvoider.for_vehicle(v, *bound, replace(settings, estimate_wind=False), (5.0, 0.0, 0.0))
    fly(v, wind, duration=4.0, yaw=0.0, avoider=off)
    plan = off.plan(off.ego.stamp)
    assert off.model is level_model(v, (np.round(off.ego.state[3]), 0.0, 0.0))
    assert plan.disturbance is v.disturbance


def test_at_the_acceleration_level_the_bound_centre_holds_its_cruise_against_the_estimate():
    v = quad("acceleration")
    wind = np.array([-4.0, 2.0, 0.0])
    base = np.array([2.0, 0.0, 0.0])            # D v_cruise: 5 m/s along x in still air
    avoider = RecedingHorizonAvoider.for_vehicle(v, base, (2.0, 2.0, 2.0), AvoiderSettings())
    fly(v, wind, duration=4.0, avoider=avoider)
    avoider.plan(avoider.ego.stamp)
    d = avoider.wind.estimate.disturbance
    assert np.allclose(d, np.asarray(v.drag) * wind, atol=0.15)
    # a = D v - d holds v against d: the centre moved by -d_hat, to within center_step
    step = avoider.wind.settings.center_step
    assert np.all(np.abs(avoider.ubar.center - (base - d)) <= step + 1e-9), (avoider.ubar.center, base - d)
    assert "disturbance estimate" in avoider.retrim_reason
    # a retrim (e.g. braking at the goal: hover) keeps holding against it
    offset = avoider.wind_offset.copy()
    avoider.retrim(np.zeros(3), "braking")
    assert np.allclose(avoider.ubar.center, offset) and np.allclose(offset, -d, atol=step)
    # noise does not move it: the next plans leave the centre where it is
    before = avoider.ubar.center.copy()
    avoider.plan(avoider.ego.stamp + 0.05)
    assert np.array_equal(avoider.ubar.center, before)


def test_set_disturbance_takes_a_disturbance_only():
    avoider = RecedingHorizonAvoider.for_vehicle(quad(), (0.0, 0.0, 0.0), (3.0, 0.2094, 0.2094), AvoiderSettings())
    assert avoider.disturbance is avoider.vehicle.disturbance
    w = Disturbance.from_bound(0.3, (0.1, 0.0, 0.0))
    avoider.set_disturbance(w)
    assert avoider.disturbance is w
    with pytest.raises(InvalidInput, match="Disturbance"):
        avoider.set_disturbance((0.1, 0.0, 0.0))


@pytest.mark.slow      # two 10 s flights of the core loop (about 10 s each)
def test_in_a_headwind_the_cruise_input_makes_ground_progress_where_it_was_blown_backwards():
    """The realistic head-on's ego with its bound shrunk to +-2 deg about the trim (so it flies the
    bound's centre, as it does when avoidance shrinks its sets) and the intruder out of range, in a
    4 m/s headwind the avoider is not told of. Trimmed for ground speed, the centre is the tilt
    that holds 5 m/s in still air: the vehicle slows, the trim follows the ground speed down, and
    it is blown backwards. Trimmed for the airspeed the estimate gives, it cruises on."""
    from reach_ca.core.scenarios.scenario import scenario_from_dict
    from reach_ca.core.design.feedback import FeedbackSettings
    from reach_ca.core.sim.closed_loop import avoider_for, fly as fly_loop, inflated_design

    path = ROOT / "config/scenarios/realistic_head_on.yaml"
    data = yaml.safe_load(path.read_text())
    data["intruders"][0].update(position=[1000.0, 500.0, 20.0], velocity=[0.0, 0.0, 0.0])
    # The vehicle without its disturbance bound: +-2 deg cannot carry the ancillary feedback (the
    # design refuses it), and the trim, not the tube, is what this test is about.
    data["vehicle"] = yaml.safe_load((path.parent / data.pop("vehicle_file")).read_text())
    data["vehicle"].pop("disturbance", None)
    data["control_bound"]["semi_axes"] = [1.0, 0.035, 0.035]
    data["ego"]["goal"] = [200.0, 0.0, 20.0]
    data["simulation"].update(wind=[-4.0, 0.0, 0.0], duration=10.0)
    data["validity"] = {"tolerance": 5.0, "speeds": [5.0], "samples": 4}
    sc = scenario_from_dict(data, path.parent)
    speeds = {}
    # Open loop: the estimate's uncertainty widens W, and +-2 deg cannot carry its feedback.
    design = replace(inflated_design(sc)[0], feedback=FeedbackSettings(mode="off"))
    for use in (True, False):
        log = fly_loop(sc, avoider=avoider_for(sc, estimate_wind=use, design=design))
        late = log.times >= 6.0
        speeds[use] = float((log.ego[late][-1, 0] - log.ego[late][0, 0]) / (log.times[late][-1] - log.times[late][0]))
    assert speeds[False] < 0.0, speeds           # the defect: blown backwards
    assert speeds[True] >= 4.0, speeds           # the cruise's 5 m/s over ground, nearly


def test_odometry_the_filter_cannot_take_restarts_it_instead_of_poisoning_it():
    est = WindEstimator(quad())
    cov = np.diag(SIGMA**2)
    est.update(EgoEstimate(0.0, np.zeros(10), cov))
    est.record_command(0.0, [0.0, 0.0, 0.0])
    huge = np.zeros(10)
    huge[3:6] = 1e308                 # valid for the validator's checks, overflows the filter
    e = est.update(EgoEstimate(0.1, huge, cov))
    assert np.all(np.isfinite(e.disturbance)) and np.all(np.isfinite(e.covariance))
    e = est.update(EgoEstimate(0.2, np.zeros(10), cov))
    assert np.all(np.isfinite(e.disturbance)) and e.status in ("converging", "no_commands")
