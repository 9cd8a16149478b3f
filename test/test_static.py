"""Static constraints (core.static, docs/math.md section 13): the geofence, altitude limits and
obstacles as rows of the program, checked by the independent verifier.

References independent of the rows and of the verifier: flights of the linear model (matrix
exponentials here, inputs piecewise constant on the designed sets) pushed toward each face by
their inputs, whose positions must stay inside the fence, and the exact distance of such flights
to a box obstacle (clipping to the box).
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.linalg import expm

import reach_ca
from reach_ca.core.design.designer import ControlSetDesigner
from reach_ca.core.scenarios.encounter import predict_intruders
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.design.static import NO_STATICS, Obstacle, statics_from_dict, verify_static

ROOT = Path(__file__).resolve().parents[1]
FENCED = ROOT / "config" / "scenarios" / "geofence_head_on.yaml"


@pytest.fixture(scope="module")
def fenced():
    return reach_ca.design(load_scenario(FENCED), nonlinear_samples=0)


@pytest.fixture(scope="module")
def unfenced():
    sc = load_scenario(FENCED)
    return sc, reach_ca.design(dataclasses.replace(sc, statics=NO_STATICS), nonlinear_samples=0)


def pushed_flights(tube: ReachTube, normals: np.ndarray, rng, extra: int = 8) -> np.ndarray:
    """Positions (S, N + 1, 3) at the grid times of flights of the linear model from points of
    the initial set, inputs constant on each step and on the boundary of its designed set: for
    each normal and final time T the input of step k pushes the mean toward the normal at T
    (midpoint of the step), plus `extra` flights with random boundary inputs. Integrated with
    the exponential of [[A, B], [0, 0]], independent of core.reach."""
    m, ctl, c = tube.model, tube.controls, tube.model.C
    n, dt, steps = m.n, ctl.dt, ctl.steps
    aug = np.zeros((n + m.m, n + m.m))
    aug[:n, :n], aug[:n, n:] = m.A, m.B
    step = expm(aug * dt)
    phi, gam = step[:n, :n], step[:n, n:]
    root = np.linalg.cholesky(ctl.shape)
    x0_root = np.linalg.cholesky(tube.initial.shape + 1e-18 * np.eye(n))
    plans = []
    push = [m.B.T @ expm(m.A.T * (d + 0.5) * dt) @ c.T for d in range(steps)]     # input pushing at lag d
    whole = [expm(m.A.T * k * dt) @ c.T for k in range(steps + 1)]
    for nrm in normals:
        for final in range(1, steps + 1):
            us = []
            for k in range(steps):
                w = push[final - k - 1] @ nrm if k < final else rng.normal(size=m.m)
                v = root.T @ w
                us.append(v / max(np.linalg.norm(v), 1e-300))
            x_dir = whole[final] @ nrm
            v0 = x0_root.T @ x_dir
            plans.append((np.array(us), v0 / max(np.linalg.norm(v0), 1e-300)))
    for _ in range(extra):
        u = rng.normal(size=(steps, m.m))
        v0 = rng.normal(size=n)
        plans.append((u / np.linalg.norm(u, axis=1, keepdims=True), v0 / np.linalg.norm(v0)))
    out = []
    for us, v0 in plans:
        x = tube.initial.center + x0_root @ v0
        path = [c @ x]
        for k in range(steps):
            u = ctl.centers[k] + ctl.a[k] * (root @ us[k])
            x = phi @ x + gam @ u
            path.append(c @ x)
        out.append(path)
    return np.array(out)


# -- the geofence scenario -------------------------------------------------------------------

def test_fenced_head_on_avoids_the_intruder_inside_the_fence(fenced):
    sc = fenced.scenario
    assert fenced.status == "safe", fenced.status_reason
    assert fenced.after.worst_margin >= 0 and fenced.static.safe
    flights = pushed_flights(fenced.ego_tube, sc.design_statics.normals, np.random.default_rng(0))
    worst = sc.design_statics.face_margins(flights.reshape(-1, 3)).min()
    assert worst >= -1e-6, f"a flight inside the designed sets leaves the fence by {-worst:.4f} m"


def test_without_the_fence_the_design_leaves_it(unfenced):
    sc, report = unfenced
    assert report.status == "safe"              # the intruder alone is avoided ...
    check = verify_static(report.ego_tube, sc.design_statics)
    assert check.worst_margin < -1.0 and check.worst_name == "fence +y"     # ... across the wall
    flights = pushed_flights(report.ego_tube, sc.design_statics.normals[1:2], np.random.default_rng(1), extra=0)
    assert sc.design_statics.face_margins(flights.reshape(-1, 3)).min() < -1.0


def test_planned_rows_are_the_support_of_the_designed_tube(fenced):
    """The program's static rows, read back as planned margins, equal the fence's margin
    computed from the designed tube's own support function at the row times: the rows are
    assembled in the order the designer writes them."""
    sc, d = fenced.scenario, fenced.design
    designer = ControlSetDesigner(sc.model, sc.control_bound, sc.settings)
    times = designer.row_times()
    statics = sc.design_statics
    for f in range(times.shape[0]):
        support = fenced.ego_tube.support(statics.normals @ sc.model.C, times[f])     # (N, K)
        np.testing.assert_allclose(d.static_margin[f], statics.offsets - support - statics.clearance, atol=2e-6)


def test_a_fence_that_cannot_be_kept_is_unsafe_not_ignored():
    sc = load_scenario(FENCED)
    # The ego starts at y = 0.5 m; a fence whose +y face is at 0.45 m already cuts its initial set.
    tight = statics_from_dict({"geofence": {"box": {"min": [-20, -20, -10], "max": [20, 0.45, 10]}}})
    report = reach_ca.design(dataclasses.replace(sc, statics=tight), nonlinear_samples=0)
    assert report.status == "unsafe" and report.design.shortfall > 0.01
    assert report.static.worst_name == "fence +y" and report.static.worst_margin < -0.01
    assert "fence +y" in report.status_reason


# -- obstacles -------------------------------------------------------------------------------

def test_box_obstacle_on_the_dodge_path_is_kept_clear():
    sc = load_scenario(FENCED)
    sc = dataclasses.replace(sc, statics=NO_STATICS)
    # A pole where the unfenced design's tube passes (its centre is near (-0.6, 1.6) m at 3.5 s).
    pole = statics_from_dict({"obstacles": [{"id": "pole", "box": {"center": [-0.6, 3.0, 0.0],
                                                                    "half_size": [0.3, 0.3, 5.0]}}],
                              "clearance": 0.2})
    ints = predict_intruders(sc)
    designer = ControlSetDesigner(sc.model, sc.control_bound, sc.settings)
    free = designer.design(sc.ego_initial, ints)
    free_tube = ReachTube(sc.model, sc.ego_initial, free.controls, sc.settings.nodes)
    assert verify_static(free_tube, pole).worst_margin < 0        # the pole is in the way
    d = designer.design(sc.ego_initial, ints, statics=pole)
    tube = ReachTube(sc.model, sc.ego_initial, d.controls, sc.settings.nodes)
    assert d.feasible and verify_static(tube, pole).safe
    assert reach_ca.verify_separation(tube, ints, sc.settings.separation).safe
    box = pole.obstacles[0]
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(12, 3))
    flights = pushed_flights(tube, dirs / np.linalg.norm(dirs, axis=1, keepdims=True), rng).reshape(-1, 3)
    gap = np.linalg.norm(flights - box.nearest(flights), axis=1).min()
    assert gap >= pole.clearance - 1e-6, f"a flight comes {gap:.4f} m from the pole (clearance 0.2 m)"


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.1, 3.0), min_size=3, max_size=3), st.floats(-180, 180),
       st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.booleans())
def test_obstacle_support_and_nearest_point(half, yaw, point, box):
    """rho(l | O) is the largest l'x over points of O (sampled), and the nearest point lies in O
    with no point of O closer (sampled)."""
    data = ({"box": {"center": [1.0, -2.0, 0.5], "half_size": half, "yaw_deg": yaw}} if box else
            {"ellipsoid": {"center": [1.0, -2.0, 0.5], "semi_axes": half}})
    ob = statics_from_dict({"obstacles": [data]}).obstacles[0]
    rng = np.random.default_rng(0)
    if box:
        pts = ob.center + (rng.uniform(-1, 1, size=(4000, 3)) * ob.half) @ ob.axes.T
        corners = ob.center + (np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * ob.half) @ ob.axes.T
        pts = np.vstack([pts, corners])
    else:
        v = rng.normal(size=(4000, 3))
        pts = ob.center + (v / np.linalg.norm(v, axis=1, keepdims=True)) * np.sqrt(np.diag(ob.shape))
    ells = rng.normal(size=(20, 3))
    ells /= np.linalg.norm(ells, axis=1, keepdims=True)
    sampled = (pts @ ells.T).max(axis=0)
    assert np.all(ob.support(ells) >= sampled - 1e-9)
    assert np.all(ob.support(ells) <= sampled + 0.1 * max(half))
    p = np.array(point)
    near = ob.nearest(p[None])[0]
    assert np.all(ob.support(ells) >= ells @ near - 1e-6)                 # near is in O
    assert np.linalg.norm(p - near) <= np.linalg.norm(pts - p, axis=1).min() + 1e-6


# -- parsing ---------------------------------------------------------------------------------

@pytest.mark.parametrize("data, words", [
    ({"geofence": {"box": {"min": [0, 0, 0], "max": [1, -1, 1]}}}, ["min < max"]),
    ({"geofence": {"box": {"min": [0, 0, 0]}}}, ["missing keys", "max"]),
    ({"geofence": {"faces": [{"normal": [0, 0, 0], "offset": 1}]}}, ["normal", "non-zero"]),
    ({"altitude": {"floor": 10, "ceiling": 5}}, ["floor < ceiling"]),
    ({"obstacles": [{"box": {"center": [0, 0, 0], "half_size": [1, 0, 1]}}]}, ["half_size", "> 0"]),
    ({"obstacles": [{"sphere": {}}]}, ["unknown keys", "sphere"]),
    ({"fence": {}}, ["unknown keys", "fence"]),
    ({"clearance": -1, "altitude": {"floor": 1}}, ["clearance"]),
])
def test_bad_static_input_says_what_was_expected(data, words):
    with pytest.raises(InvalidInput) as err:
        statics_from_dict(data)
    for w in words:
        assert w in str(err.value)


def test_faces_and_altitude_parse_to_unit_normals_in_the_design_frame():
    s = statics_from_dict({"geofence": {"faces": [{"normal": [0, 2, 0], "offset": 5, "name": "wall"}]},
                           "altitude": {"floor": 1.0, "ceiling": 30.0}})
    assert s.names == ("wall", "altitude floor", "altitude ceiling")
    np.testing.assert_allclose(s.face_margins(np.array([[0.0, 2.5, 10.0]])), [[0.0, 9.0, 20.0]])
    turned = s.in_frame(np.pi / 2)          # heading +y: the world's +y wall is ahead (+x of H)
    np.testing.assert_allclose(turned.face_margins(np.array([[2.5, 0.0, 10.0]])), [[0.0, 9.0, 20.0]], atol=1e-12)
    ob = Obstacle("o", "ellipsoid", np.array([0.0, 3.0, 0.0]), shape=np.diag([1.0, 4.0, 9.0]))
    assert np.allclose(ob.rotated(np.eye(3)).center, ob.center)


# -- the receding-horizon avoider ----------------------------------------------------------------

def test_closed_loop_keeps_the_intruder_clear_inside_the_fence():
    from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly

    sc = load_scenario(FENCED)
    # No wall-clock deadline (the core loop's default): every plan is a design, whatever else runs.
    log = fly(sc, FlightSettings(duration=6.0), avoider=avoider_for(sc))
    assert log.min_distance >= sc.settings.separation
    assert sc.statics.face_margins(log.ego).min() >= 0.0
    levels = [p[1] for p in log.plans]
    assert levels.count("OK") == len(levels), [p for p in log.plans if p[1] != "OK"][:3]
    assert all(pl.check.static is not None and pl.check.static.safe for _, _, pl in log.tubes)


def test_with_no_intruder_in_range_the_sets_are_designed_inside_the_fence():
    from reach_ca.core.sim.closed_loop import avoider_for

    sc = load_scenario(FENCED)
    tight = statics_from_dict({"geofence": {"box": {"min": [-20, -20, -10], "max": [20, 0.9, 10]}}})
    av = avoider_for(dataclasses.replace(sc, statics=tight), max_track_range=0.5)
    av.update_ego(sc.ego)
    for tr in sc.design_tracks:
        av.update_track(tr)
    plan = av.plan(0.0)
    assert plan.tracks_used == () and "out of range" in plan.tracks_dropped["intruder_1"]
    # The full bound would cross the +y face by metres; the sets are designed inside it instead.
    bound = ReachTube(sc.model, sc.ego_initial, av.designer.bound_tube(), sc.settings.nodes)
    assert verify_static(bound, tight).worst_margin < -1.0
    assert plan.source == "designed" and plan.level == "OK" and plan.check.static.safe, plan.message
    flights = pushed_flights(plan.ego_tube, tight.normals, np.random.default_rng(3))
    assert tight.face_margins(flights.reshape(-1, 3)).min() >= -1e-6
