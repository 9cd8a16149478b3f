"""Designs of whole encounters (docs/math.md sections 6-8): safety, refinement, the verifier, the
nonlinear check.

References: the minimum pairwise distance between densely sampled boundary points of the two
position sets (support points over a Fibonacci sphere, then shrinking caps around the best pair),
the objective recomputed from the designed controls, and excursions measured by sampling
directions, none of which use the verifier's or the check's search.
"""

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

import reach_ca
from reach_ca import ControlSetDesigner, Ellipsoid, ReachTube, load_scenario, verify_separation
from reach_ca.core.design.nonlinear_check import boundary_trajectories, check_nonlinear
from reach_ca.core.scenarios.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"
HEAD_ON = SCENARIOS / "head_on.yaml"
DIVERGING = SCENARIOS / "diverging.yaml"


@pytest.fixture(scope="module")
def head_on():
    return reach_ca.design(load_scenario(HEAD_ON))


def fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)


def cap(rng, centre, radius, n):
    """centre and n random unit vectors within `radius` rad of it."""
    v = rng.normal(size=(n, 3))
    v -= np.outer(v @ centre, centre)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ang = radius * np.sqrt(rng.uniform(size=(n, 1)))
    return np.vstack([centre, np.cos(ang) * centre + np.sin(ang) * v])


def brute_distance(a, b, seed=0):
    """min |x - y| over boundary points x of a, y of b (EllipsoidSums, 3-D): exposed points from a
    dense sphere of directions, then 12 rounds of halving caps around the best pair so far."""
    rng = np.random.default_rng(seed)
    dirs = fibonacci_sphere(6000)
    dist, j = cKDTree(b.support_point(dirs)).query(a.support_point(dirs))
    i = int(np.argmin(dist))
    best, la, lb = dist[i], dirs[i], dirs[j[i]]
    radius = 0.1
    for _ in range(12):
        da, db = cap(rng, la, radius, 1500), cap(rng, lb, radius, 1500)
        dist, j = cKDTree(b.support_point(db)).query(a.support_point(da))
        i = int(np.argmin(dist))
        if dist[i] < best:
            best, la, lb = dist[i], da[i], db[j[i]]
        radius *= 0.5
    return best


def relative(x, ref):
    return abs(x - ref) / max(1.0, abs(ref))


# ---------------------------------------------------------------------------------------------

def test_head_on_is_meaningful_and_designed_safe(head_on):
    assert head_on.margin_before < -1.0          # with Ubar held the tubes overlap by metres
    assert head_on.status == "safe"
    assert head_on.verified_margin >= 0.0
    assert head_on.design.feasible
    assert head_on.to_dict()["status"] == "safe"


def _shipped(path: Path) -> Path:
    """A scenario file the package ships (docs/scenarios.md lists them): missing is a failure."""
    assert path.is_file(), f"{path.relative_to(ROOT)} is a shipped scenario and is missing"
    return path


def _diverging():
    return yaml.safe_load(_shipped(DIVERGING).read_text())


def test_diverging_is_safe_with_larger_sets_than_its_head_on_twin():
    """The paper's Fig. 3 claim, on equal terms: diverging.yaml against the same file with the
    intruder's velocity set back to head_on's (-0.2, 0, 0) m/s: vehicles moving apart need less
    restriction, so the designed sets are larger (sum of alpha)."""
    data = _diverging()
    twin = copy.deepcopy(data)
    twin["intruders"][0]["velocity"] = [-0.2, 0.0, 0.0]
    div = reach_ca.design(scenario_from_dict(data, SCENARIOS), nonlinear_samples=0, samples_per_step=4)
    head = reach_ca.design(scenario_from_dict(twin, SCENARIOS), nonlinear_samples=0, samples_per_step=4)
    for report in (div, head):
        assert report.margin_before < 0.0
        assert report.status == "safe" and report.verified_margin >= 0.0
    assert div.alpha.sum() > head.alpha.sum()


def test_diverging_and_head_on_files_compare_directly(head_on):
    """diverging.yaml says it differs from head_on.yaml only in the intruder's velocity, so the
    two designs compare directly (the paper's Figs. 2 and 3): hold the files to that, and to the
    claim that the diverging sets are larger."""
    data = _diverging()
    ours = yaml.safe_load(HEAD_ON.read_text())
    for d in (data, ours):
        for key in ("name", "description"):
            d.pop(key, None)
        d["intruders"][0].pop("velocity")
    assert data == ours
    div = reach_ca.design(load_scenario(DIVERGING), nonlinear_samples=0, samples_per_step=4)
    assert div.status == "safe" and div.margin_before < 0.0
    assert div.alpha.sum() > head_on.alpha.sum()


def test_refinement_never_lowers_the_objective(head_on):
    d = head_on.design
    hist = np.array(d.history)
    assert len(hist) >= 2 and d.solutions == len(hist)
    assert np.all(np.diff(hist) >= -1e-6 * np.maximum(1.0, np.abs(hist[:-1])))
    assert d.objective >= d.objective_fixed - 1e-9
    assert d.objective_fixed == hist[0]
    assert d.refinement_gain > 0.0                # on this encounter it buys something
    # The reported objective is the one the designed controls give (slack zero):
    # mu'a / N - w_smooth ||W (q_{k+1} - q_k)||_F, W = diag(Mbar)^-1/2.
    s = head_on.scenario.settings
    w = 1.0 / np.sqrt(np.diag(head_on.scenario.control_bound.shape))
    q, a = d.controls.centers, d.controls.a
    mine = np.dot(s.mu, a) / s.steps - s.smoothness * np.linalg.norm((q[1:] - q[:-1]) * w)
    assert d.objective == pytest.approx(mine, rel=1e-6, abs=1e-9)


def _match_times(report_times, times):
    idx = np.array([int(np.argmin(np.abs(report_times - t))) for t in times])
    assert np.allclose(report_times[idx], times, atol=1e-12)
    return idx


def test_verifier_looks_between_the_grid_points():
    """Constraints at t_k only (constraint_phases = 1) and no buffer: the plan meets every row,
    the verifier agrees at every t_k (it can only find a better direction than the program's),
    and it finds the tube too close between two grid points, so the design is unsafe.
    The torque bound is pinned at 3e-5 N m (head_on.yaml's first value; measured dip -1.4 mm)
    so the test does not move with the scenario file's tuning."""
    data = yaml.safe_load(HEAD_ON.read_text())
    data["control_bound"]["semi_axes"] = [0.1, 3.0e-5, 3.0e-5]
    scenario = scenario_from_dict(data, SCENARIOS)
    settings = dataclasses.replace(scenario.settings, constraint_phases=1, buffer=0.0)
    designer = ControlSetDesigner(scenario.model, scenario.control_bound, settings)
    intruders = reach_ca.predict_intruders(scenario)
    d = designer.design(scenario.ego_initial, intruders)
    assert d.feasible and d.planned_margin.min() >= -1e-7
    ego = ReachTube(scenario.model, scenario.ego_initial, d.controls, settings.nodes)
    rep = verify_separation(ego, intruders, settings.separation, samples_per_step=8)
    grid = designer.row_times()[0]
    idx = _match_times(rep.times, grid)
    planned, verified = d.planned_margin[0, :, 0], rep.margins[idx, 0]
    assert np.all(verified >= planned - 1e-9)
    assert np.all(verified <= planned + 1e-4)     # the refined directions are close to the best
    on_grid = np.isclose((rep.times / settings.dt) % 1.0, 0.0, atol=1e-9) | \
        np.isclose((rep.times / settings.dt) % 1.0, 1.0, atol=1e-9)
    assert np.any(~on_grid)
    assert rep.margins[on_grid].min() >= -1e-7
    assert rep.margins[~on_grid].min() < -5e-4    # the dip between grid points
    assert not rep.safe and rep.worst_margin < -5e-4
    k = rep.worst_time / settings.dt
    assert abs(k - round(k)) > 0.05


def test_verifier_matches_planned_margins_on_all_rows(head_on):
    """The default design (grid points and midpoints): at every row time the verifier's margin is
    at least the planned one and close to it."""
    d = head_on.design
    designer = ControlSetDesigner(head_on.scenario.model, head_on.scenario.control_bound,
                                  head_on.scenario.settings)
    times = designer.row_times()
    idx = _match_times(head_on.after.times, times.ravel()).reshape(times.shape)
    verified = head_on.after.margins[idx, 0]
    assert np.all(verified >= d.planned_margin[..., 0] - 1e-9)
    assert np.all(verified <= d.planned_margin[..., 0] + 1e-4)
    assert d.planned_margin.min() >= head_on.scenario.settings.buffer - 1e-7
    # binding: the (time, intruder) of the smallest planned margin
    f, r, j = np.unravel_index(np.argmin(d.planned_margin), d.planned_margin.shape)
    assert d.binding == (pytest.approx(times[f, r]), j)


@pytest.mark.parametrize("which", ["worst", "grid", "early", "late"])
def test_verifier_distance_matches_brute_force(head_on, which):
    rep, ego, intr = head_on.after, head_on.ego_tube, head_on.intruders[0]
    target = {"worst": rep.worst_time, "grid": 3.0, "early": 1.3, "late": 4.6}[which]
    i = int(np.argmin(np.abs(rep.times - target)))
    t = rep.times[i]
    a = ego.set_at(t, head_on.scenario.model.C)
    b = intr.tube.set_at(t + intr.offset, intr.model.C)
    claimed = rep.margins[i, 0] + head_on.scenario.settings.separation
    brute = brute_distance(a, b)
    assert brute >= claimed - 1e-9               # the verifier never claims more room than there is
    assert brute <= claimed + 1e-6               # and finds the true distance


def _worst_times_match_brute_force(report_like, ego, intruders, separation):
    for j, intr in enumerate(intruders):
        i = int(np.argmin(report_like.margins[:, j]))
        t = report_like.times[i]
        a = ego.set_at(t, ego.model.C)
        b = intr.tube.set_at(t + intr.offset, intr.model.C)
        claimed = report_like.margins[i, j] + separation
        assert claimed > 0.1                      # apart: the distance is a distance
        brute = brute_distance(a, b, seed=j)
        assert claimed - 1e-9 <= brute <= claimed + 1e-6


def test_verifier_reads_an_old_track_forwards(head_on):
    """Tracks 0.4 s old at the design's start (offset not a multiple of dt): the verifier's
    stacked sets (shifted phase grid) against the intruder's tube read at t + offset directly."""
    scenario = head_on.scenario
    intruders = reach_ca.predict_intruders(scenario, start=0.4)
    assert intruders[0].offset == pytest.approx(0.4)
    rep = verify_separation(head_on.ego_tube, intruders, scenario.settings.separation, samples_per_step=4)
    _worst_times_match_brute_force(rep, head_on.ego_tube, intruders, scenario.settings.separation)


@pytest.mark.parametrize("variant", ["two_intruders", "quadrotor_intruder"])
def test_designs_with_other_intruders_verify_against_brute_force(variant):
    """Several intruders (each column of the report its own), and an intruder predicted with the
    hover model (a 10-state tube) instead of the double integrator."""
    if variant == "two_intruders":
        scenario = load_scenario(_shipped(SCENARIOS / "two_intruders.yaml"))
    else:
        data = yaml.safe_load(HEAD_ON.read_text())
        data["intruders"][0].update(model="quadrotor", beta=0.05)
        data["intruders"][0].pop("accel_sigma", None)
        scenario = scenario_from_dict(data, SCENARIOS)
    report = reach_ca.design(scenario, nonlinear_samples=0, samples_per_step=4)
    if variant == "quadrotor_intruder":
        assert report.intruders[0].model.n == 10
    _worst_times_match_brute_force(report.after, report.ego_tube, report.intruders,
                                   scenario.settings.separation)


def test_verifier_margin_before_design_is_an_overlap(head_on):
    """Ubar held: at the worst time the two position sets intersect, shown by a point that the
    support functions of both sets admit (in both along many directions)."""
    rep = head_on.before
    t = rep.worst_time
    a = head_on.bound_tube.set_at(t, head_on.scenario.model.C)
    b = head_on.intruders[0].tube.set_at(t, head_on.intruders[0].model.C)
    assert rep.worst_margin < -head_on.scenario.settings.separation   # overlap, not only too close
    x = b.center                                   # the intruder's centre lies in the ego's set
    dirs = fibonacci_sphere(2000)
    assert np.all(dirs @ x <= a.support(dirs))


# ---------------------------------------------------------------------------------------------
# Nonlinear check.

class MixedTube:
    """Flights from `flown` (its initial set and controls), measured against `measured`'s sets."""

    def __init__(self, flown, measured):
        self.model, self.initial, self.controls = flown.model, flown.initial, flown.controls
        self.nodes = measured.nodes
        self.stacked_sets = measured.stacked_sets


def sampled_excursion(tube, times, positions, dirs):
    """max over sampled unit l of l'x - rho(l | position set): a lower bound of the distance of x
    outside the set (negative: inside), (S, T)."""
    out = np.empty(positions.shape[:2])
    for j, t in enumerate(times):
        sup = tube.set_at(t, tube.model.C).support(dirs)
        out[:, j] = (positions[:, j] @ dirs.T - sup).max(axis=1)
    return out


def refined_excursion(tube, t, x, seed=0):
    """max over unit l of l'x - rho(l | position set at t) for one point x: a sphere of
    directions, then halving caps around the best one (a lower bound that converges)."""
    rng = np.random.default_rng(seed)
    pos = tube.set_at(t, tube.model.C)
    dirs = fibonacci_sphere(3000)
    vals = dirs @ x - pos.support(dirs)
    best_l, best = dirs[int(np.argmax(vals))], vals.max()
    radius = 0.1
    for _ in range(16):
        cand = cap(rng, best_l, radius, 400)
        vals = cand @ x - pos.support(cand)
        if vals.max() > best:
            best, best_l = vals.max(), cand[int(np.argmax(vals))]
        radius *= 0.5
    return best


def test_designed_tube_holds_the_nonlinear_flights(head_on):
    nl = head_on.nonlinear
    assert nl.max_excursion < 0.01
    dirs = fibonacci_sphere(1500)
    mine = sampled_excursion(head_on.ego_tube, nl.times, nl.positions, dirs)
    assert mine.max() < 0.01
    assert np.all(nl.excursion >= np.maximum(mine, 0.0) - 1e-9)


def test_nonlinear_check_has_teeth_too_small_initial_set(head_on):
    """Design for an initial set 10x smaller in radius, fly from the real one: the flights leave
    the tube, and the check measures by how much (against directions sampled here)."""
    scenario = head_on.scenario
    real = scenario.ego_initial
    small = Ellipsoid(real.center, 0.01 * real.shape)
    designer = ControlSetDesigner(scenario.model, scenario.control_bound, scenario.settings)
    d = designer.design(small, list(head_on.intruders))
    measured = ReachTube(scenario.model, small, d.controls, scenario.settings.nodes)
    flown = ReachTube(scenario.model, real, d.controls, scenario.settings.nodes)
    nl = check_nonlinear(scenario.vehicle, MixedTube(flown, measured), samples=16)
    assert nl.max_excursion > 0.02
    mine = sampled_excursion(measured, nl.times, nl.positions, fibonacci_sphere(3000))
    assert np.all(nl.excursion >= np.maximum(mine, 0.0) - 1e-9)
    s_i, t_i = np.unravel_index(np.argmax(nl.excursion), nl.excursion.shape)
    exact = refined_excursion(measured, nl.times[t_i], nl.positions[s_i, t_i])
    assert nl.max_excursion == pytest.approx(exact, rel=1e-6)
    # the same flights against the tube they came from stay inside (up to the 1 cm tolerance)
    assert check_nonlinear(scenario.vehicle, flown, samples=16).max_excursion < 0.01


def test_nonlinear_check_has_teeth_inputs_outside_the_sets(head_on):
    """Fly the designed controls, measure against sets with alpha / 4: no excursion at t = 0
    (same initial set), a growing one later that only the inputs can cause."""
    ego = head_on.ego_tube
    c = ego.controls
    shrunk = ReachTube(ego.model, ego.initial,
                       reach_ca.ControlTube(c.dt, c.centers, c.alpha / 4.0, c.shape), ego.nodes)
    nl = check_nonlinear(head_on.scenario.vehicle, MixedTube(ego, shrunk), samples=16)
    assert nl.excursion[:, 0].max() == pytest.approx(0.0, abs=1e-9)
    assert nl.max_excursion > 0.02
    assert nl.excursion[:, -1].max() > nl.excursion[:, len(nl.times) // 4].max()
    times, pos = boundary_trajectories(head_on.scenario.vehicle, ego, samples=16)
    np.testing.assert_allclose(pos, nl.positions)       # same flights: the excursion is the sets'
