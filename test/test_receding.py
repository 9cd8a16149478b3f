"""The avoider's loop without ROS (reach_ca.core.online.receding): what it plans when inputs are
missing, late or wrong, and when the solver fails (docs/faults.md)."""

from pathlib import Path

import numpy as np
import pytest

from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.core.base.errors import SolverFailure
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.tubes.tracks import EgoEstimate, Track

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIOS / "head_on.yaml")


def ego_at(scenario, stamp, shift=0.0):
    x = scenario.ego_initial.center.copy()
    x[0] += 0.2 * stamp + shift
    return EgoEstimate(stamp, x, np.diag(np.r_[[1e-4] * 3, [2.5e-5] * 3, [1e-8] * 2, [4e-10] * 2]))


def track_at(scenario, stamp, track_id="intruder_1", position=None):
    tr = scenario.tracks[0]
    p = tr.position + tr.velocity * stamp if position is None else np.asarray(position, float)
    return Track(track_id, stamp, p, tr.velocity, np.diag([4e-4] * 3 + [2.5e-5] * 3))


@pytest.fixture
def avoider(scenario):
    return avoider_for(scenario)


def test_nothing_before_the_first_ego_estimate(avoider, scenario):
    avoider.update_track(track_at(scenario, 0.0))
    plan = avoider.plan(0.0)
    assert plan.tube is None and plan.level == "ERROR" and "no valid ego odometry" in plan.message


def test_safe_design_is_checked_independently(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    plan = avoider.plan(0.0)
    assert plan.source == "designed" and plan.level == "OK"
    assert plan.check.finite and plan.check.inside_bound and plan.check.separation.safe
    assert plan.verified_margin >= 0 and "safe" in plan.message
    assert np.all(np.isfinite(plan.tube.centers)) and np.all(np.isfinite(plan.tube.alpha))


def test_no_intruder_gives_the_bound(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 0.0))
    plan = avoider.plan(0.0)
    assert plan.source == "bound" and plan.level == "OK"
    assert np.allclose(plan.tube.alpha, 1.0) and np.allclose(plan.tube.centers, scenario.control_bound.center)


def test_odometry_timeout_gives_the_fallback(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    avoider.plan(0.0)
    plan = avoider.plan(0.6)   # odom_timeout is 0.5 s
    assert plan.source == "fallback" and plan.level == "ERROR"
    assert "odometry is 0.60 s old" in plan.message
    assert np.allclose(plan.tube.alpha, 0.0) and np.allclose(plan.tube.centers, 0.0)


def test_stale_track_is_dropped_with_its_reason(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 1.2))
    avoider.update_track(track_at(scenario, 0.0))      # 1.2 s old, track_timeout 1 s
    plan = avoider.plan(1.2)
    assert plan.source == "bound"
    assert "stale" in plan.tracks_dropped["intruder_1"] and "dropped 1 track" in plan.message


def test_old_track_is_predicted_forward(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 0.5))
    avoider.update_track(track_at(scenario, 0.2))
    plan = avoider.plan(0.5)
    assert plan.source == "designed"
    assert plan.intruder_tubes[0].offset == pytest.approx(0.3)


def test_far_track_is_out_of_range(scenario):
    avoider = avoider_for(scenario, max_track_range=5.0)
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0, "far", position=[40.0, 0.0, 0.0]))
    plan = avoider.plan(0.0)
    assert plan.source == "bound" and "out of range" in plan.tracks_dropped["far"]


def test_infeasible_encounter_is_flagged_with_what_binds():
    scenario = load_scenario(SCENARIOS / "infeasible.yaml")
    avoider = avoider_for(scenario)
    avoider.update_ego(ego_at(scenario, 0.0))
    tr = scenario.tracks[0]
    avoider.update_track(Track(tr.track_id, 0.0, tr.position, tr.velocity, tr.covariance))
    plan = avoider.plan(0.0)
    assert plan.source == "designed" and plan.level == "ERROR"
    assert plan.verified_margin < 0 and not plan.check.safe
    assert "UNSAFE" in plan.message and tr.track_id in plan.message and "binds at t+" in plan.message


def test_solver_failure_flies_the_previous_tube_then_the_fallback(avoider, scenario, monkeypatch):
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    first = avoider.plan(0.0)
    assert first.source == "designed"

    def fail(*args, **kwargs):
        raise SolverFailure("CLARABEL returned status 'user_limit' (expected optimal)")
    monkeypatch.setattr(avoider.designer, "design", fail)
    dt = scenario.settings.dt
    # 2 steps later: the previous tube shifted by 2 steps, WARN.
    avoider.update_ego(ego_at(scenario, 2 * dt))
    avoider.update_track(track_at(scenario, 2 * dt))
    plan = avoider.plan(2 * dt)
    assert plan.source == "previous" and plan.level == "WARN" and "shifted by 2 steps" in plan.message
    assert plan.start == pytest.approx(2 * dt)
    assert np.allclose(plan.tube.centers[:-2], first.tube.centers[2:])
    assert np.allclose(plan.tube.alpha[:-2], first.tube.alpha[2:]) and np.allclose(plan.tube.alpha[-2:], 0)
    # Once fewer than min_previous_steps (4) of the first tube are left: the fallback, ERROR.
    t = (scenario.settings.steps - 3) * dt
    avoider.update_ego(ego_at(scenario, t))
    avoider.update_track(track_at(scenario, t))
    plan = avoider.plan(t)
    assert plan.source == "fallback" and plan.level == "ERROR" and "no usable previous tube" in plan.message


def test_after_an_unsafe_plan_a_failed_design_flies_that_plan_on_and_says_it_is_unsafe(avoider, scenario,
                                                                                      monkeypatch):
    """The tube flown on after a failed design is the one the controller was flying (the newest
    design, UNSAFE too), with its own verdict (ERROR, its margin): not an older safe tube, whose
    check was for a start the vehicle has left and predictions that are out of date (it used to
    be flown as WARN with that tube's positive margin, the intruder then 0.1 m away)."""
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    assert avoider.plan(0.0).check.safe
    dt = scenario.settings.dt
    ego = ego_at(scenario, dt)
    avoider.update_ego(ego)
    avoider.update_track(track_at(scenario, dt, position=ego.state[:3] + [0.1, 0.0, 0.0]))
    unsafe = avoider.plan(dt)
    assert unsafe.source == "designed" and not unsafe.check.safe

    def fail(*args, **kwargs):
        raise SolverFailure("CLARABEL returned status 'user_limit' (expected optimal)")
    monkeypatch.setattr(avoider.designer, "design", fail)
    avoider.update_ego(ego_at(scenario, 2 * dt))
    plan = avoider.plan(2 * dt)
    assert plan.source == "previous" and "shifted by 1 steps" in plan.message
    assert np.allclose(plan.tube.centers[:-1], unsafe.tube.centers[1:])
    assert plan.level == "ERROR" and "UNSAFE" in plan.message and plan.verified_margin == unsafe.verified_margin


def test_a_tiny_deadline_never_returns_an_unchecked_tube(scenario):
    avoider = avoider_for(scenario, deadline=1e-4)
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    plan = avoider.plan(0.0)
    assert plan.source in ("designed", "fallback")
    if plan.source == "designed":
        assert plan.check is not None
    else:
        assert plan.level == "ERROR" and "deadline" in plan.message


def test_settings_are_validated(scenario):
    with pytest.raises(ValueError, match="track_timeout"):
        avoider_for(scenario, track_timeout=-1.0)
    with pytest.raises(ValueError, match="confidence"):
        avoider_for(scenario, confidence=1.5)


def _fly_three_updates(avoider, scenario):
    plans = []
    for t in (0.0, 0.1, 0.2):
        avoider.update_ego(ego_at(scenario, t))
        avoider.update_track(track_at(scenario, t))
        plans.append(avoider.plan(t))
    return plans


def test_an_online_update_is_one_solve_from_the_checks_directions(avoider, scenario):
    """After a design that met its rows, the next update starts from the directions the tube
    check found for that tube (no search before the solve) and solves once; it is still checked."""
    first, second, third = _fly_three_updates(avoider, scenario)
    assert first.design.solutions > 1                        # the first update alternates
    for plan in (second, third):
        assert plan.design.solutions == 1 and plan.design.refine_time == 0.0
        assert plan.level == "OK" and plan.verified_margin >= 0
    # the directions it solved with are the previous check's at the row times (no elapsed step)
    rows = avoider.designer.row_times()
    at = np.searchsorted(second.check.separation.times, rows.ravel() - 1e-9)
    carried = second.check.separation.directions[at].reshape(rows.shape + (1, 3))
    np.testing.assert_allclose(third.design.directions, carried, atol=1e-12)


def test_a_jump_in_the_geometry_gets_a_refinement_round(avoider, scenario):
    """The same track re-associated 1 m to the side: the carried directions no longer meet the
    rows, so the update searches against its own tube and solves again, and the plan is safe."""
    _fly_three_updates(avoider, scenario)
    avoider.update_ego(ego_at(scenario, 0.3))
    avoider.update_track(track_at(scenario, 0.3, position=[1.0, 1.0, 0.0]))
    plan = avoider.plan(0.3)
    assert plan.design.history[0] < 0                        # the first solve fell short (penalty active)
    assert plan.design.solutions == 2 and plan.design.feasible
    assert plan.level == "OK" and plan.verified_margin >= 0


def test_fixed_directions_are_not_replaced_by_the_checks(scenario):
    """directions 'fixed' (the paper's) keeps the program's own directions across updates."""
    from dataclasses import replace
    avoider = avoider_for(scenario, design=replace(scenario.settings, directions="fixed"))
    first, second, _ = _fly_three_updates(avoider, scenario)
    np.testing.assert_allclose(second.design.directions, first.design.directions, atol=1e-12)


def test_a_first_design_head_on_at_zero_offset_escapes_across(scenario):
    """Centres closing head on along the nominal directions: the alternation from them stalls far
    short of the rows, so the designer starts again from the perpendicular directions and finds
    the safe design that exists (the first plan of a new track, within the node's 0.2 s deadline)."""
    from reach_ca.core.sets.ellipsoid import Ellipsoid
    from reach_ca.core.tubes.intruder import predict
    avoider = avoider_for(scenario)
    ego, track = ego_at(scenario, 0.3), track_at(scenario, 0.3, position=[1.0, 0.5, 0.0])
    initial = Ellipsoid(ego.state, avoider._kappa2 * ego.covariance)
    intruders = [predict(track, 0.3, 0.25, 20, avoider.prediction)]
    nominal_only = avoider.designer.design(initial, intruders, avoider.designer.nominal_directions(initial, intruders))
    assert nominal_only.shortfall > 1.0                    # the paper's directions alone: hopeless
    avoider.update_ego(ego)
    avoider.update_track(track)
    plan = avoider.plan(0.3)
    assert plan.design.starts > 1 and plan.design.feasible
    assert plan.level == "OK" and plan.verified_margin >= 0
    assert plan.design.objective >= nominal_only.objective


def test_a_first_design_that_meets_its_rows_tries_no_other_start(avoider, scenario):
    avoider.update_ego(ego_at(scenario, 0.0))
    avoider.update_track(track_at(scenario, 0.0))
    assert avoider.plan(0.0).design.starts == 1


def test_a_new_track_head_on_at_zero_offset_also_escapes_across(avoider, scenario):
    """The same restarts when the track set changes while a previous tube exists (the design
    then starts from the nominal directions searched against that tube)."""
    _fly_three_updates(avoider, scenario)
    ego = ego_at(scenario, 1.5)                          # intruder_1 is stale by then (track_timeout 1 s)
    avoider.update_ego(ego)
    avoider.update_track(track_at(scenario, 1.5, "intruder_2", position=ego.state[:3] + [1.94, 0.0, 0.0]))
    plan = avoider.plan(1.5)
    assert plan.tracks_used == ("intruder_2",) and "intruder_1" in plan.tracks_dropped
    assert plan.design.starts > 1 and plan.level == "OK" and plan.verified_margin >= 0


def test_settings_swapped_during_a_plan_take_effect_at_the_next_plan(scenario, monkeypatch):
    """The node swaps `settings` on its executor thread while the planner thread is inside
    `plan` (docs/math.md section 9). Here a second thread swaps them while every design runs:
    each plan must give its design (deadline) and its tube check (verify_samples) the snapshot
    that was current when the plan started, stamp that snapshot into the Plan, and the swapped
    values must be the ones the next plan uses."""
    import threading
    from dataclasses import replace

    from reach_ca.core.online import receding

    avoider = avoider_for(scenario)
    first = avoider.settings
    other = replace(first, deadline=9.0, verify_samples=4, track_timeout=2.0)
    assert (first.deadline, first.verify_samples) != (other.deadline, other.verify_samples)
    given: list[dict] = []                    # per plan: the values its pieces were handed
    in_design, swapped = threading.Event(), threading.Event()
    real_design, real_verify = avoider.designer.design, receding.verify_many

    def design(*args, deadline, **kwargs):
        given[-1]["deadline"] = deadline
        in_design.set()
        assert swapped.wait(10.0), "the swapping thread did not answer"
        swapped.clear()
        return real_design(*args, deadline=deadline, **kwargs)

    def verify(checks, separation, samples, **kwargs):
        given[-1]["verify_samples"] = samples
        return real_verify(checks, separation, samples, **kwargs)

    monkeypatch.setattr(avoider.designer, "design", design)
    monkeypatch.setattr(receding, "verify_many", verify)
    plans_to_run = 4
    stop = threading.Event()

    def swapper():
        for _ in range(plans_to_run):
            if not in_design.wait(10.0) or stop.is_set():
                return
            in_design.clear()
            avoider.settings = other if avoider.settings is first else first   # what AvoiderNode._apply does
            swapped.set()

    thread = threading.Thread(target=swapper, daemon=True)
    thread.start()
    plans, current_at_start = [], []
    try:
        for i in range(plans_to_run):
            t = i * scenario.settings.dt
            avoider.update_ego(ego_at(scenario, t))
            avoider.update_track(track_at(scenario, t))
            current_at_start.append(avoider.settings)
            given.append({})
            plans.append(avoider.plan(t))
    finally:
        stop.set()
        in_design.set()
        thread.join(10.0)
    for i, plan in enumerate(plans):
        assert plan.source == "designed", plan.message
        assert plan.settings is current_at_start[i], f"plan {i} is stamped with a snapshot it did not start with"
        assert given[i] == {"deadline": plan.settings.deadline, "verify_samples": plan.settings.verify_samples}, \
            f"plan {i} mixed settings: handed {given[i]}, started with deadline {plan.settings.deadline}, " \
            f"verify_samples {plan.settings.verify_samples}"
    # Every plan's design saw a swap, so the snapshots alternate: each change took effect at the next plan.
    expected = [first if i % 2 == 0 else other for i in range(plans_to_run)]
    assert all(p.settings is s for p, s in zip(plans, expected))
