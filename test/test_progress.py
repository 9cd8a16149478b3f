"""The progress objective and the preferred sense (docs/math.md section 17).

References: the objective written again in CVXPY without Parameters (hard separation rows), the
designed tube's mean path computed from its own support function, and the verifier."""

import dataclasses
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import yaml

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.designer import ControlSetDesigner
from reach_ca.core.design.program import ControlSetProgram, ProgressTerms
from reach_ca.core.design.settings import DesignSettings, ProgressGoal
from reach_ca.core.design.verify import verify_separation
from reach_ca.core.scenarios.scenario import scenario_from_dict
from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.core.tubes.reach import ReachTube

from test_program import F, J, M, N, random_lifts, random_numbers, rows

ROOT = Path(__file__).resolve().parents[1]


def reference_progress(lifts, ells, spread, b, mu, smooth, terms, floor=None):
    """mu'a/N - smooth ||dz||_F - w ||y - y_nom||_F / sqrt(F N) + pull' mean(y - y_nom), hard rows
    (and with `floor` (N,), a >= floor)."""
    z, a = cp.Variable((N, M)), cp.Variable(N)
    cons = [cp.norm(z, 2, axis=1) + a <= 1, a >= (0 if floor is None else floor), a <= 1]
    for f, per_j in enumerate(rows(lifts, ells, spread, z, a)):
        cons += [lhs <= b[f, :, j] for j, lhs in enumerate(per_j)]
    dev = cp.hstack([lift @ cp.vec(z, order="C") - terms.y_nominal[f].ravel() for f, lift in enumerate(lifts)])
    mean_dev = sum(cp.reshape(dev[f * N * 3:(f + 1) * N * 3], (N, 3), order="C").sum(axis=0)
                   for f in range(F)) / (F * N)
    g = np.asarray(terms.direction)
    lag = cp.hstack([cp.pos(-(cp.reshape(dev[f * N * 3:(f + 1) * N * 3], (N, 3), order="C") @ g)) for f in range(F)])
    obj = (mu @ a / N - smooth * cp.norm(z[1:] - z[:-1], "fro") - terms.weight * cp.norm(dev, 2) / np.sqrt(F * N)
           + terms.pull @ mean_dev - terms.lag_weight * cp.sum(lag) / (F * N))
    prob = cp.Problem(cp.Maximize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return prob.value, z.value, a.value


def random_progress_case(seed):
    """A random program's lifts, its numbers and progress terms toward a random unit goal."""
    lifts = random_lifts(seed)
    numbers = random_numbers(seed + 10, lifts)
    rng = np.random.default_rng(seed)
    g = rng.normal(size=3)
    terms = ProgressTerms(rng.normal(scale=0.5, size=(F, N, 3)), 0.3, np.array([0.1, -0.15, 0.05]), 0.4,
                          g / np.linalg.norm(g))
    return lifts, numbers, terms


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_progress_program_matches_an_independent_statement(seed):
    lifts, numbers, terms = random_progress_case(seed)
    prog = ControlSetProgram(lifts, M, J, "soc", objective="progress")
    size = prog.solve(*numbers)                     # no terms: the size decides (1e-6 on the deviation)
    sol = prog.solve(*numbers, progress=terms)
    ref_obj, ref_z, ref_a = reference_progress(lifts, *numbers, terms)
    assert sol.shortfall < 1e-8
    assert sol.objective == pytest.approx(ref_obj, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(sol.z, ref_z, atol=5e-4)
    np.testing.assert_allclose(sol.a, ref_a, atol=5e-4)
    # The size program's optimum is the paper's, whatever the progress family holds.
    paper = ControlSetProgram(lifts, M, J, "soc").solve(*numbers)
    assert size.objective == pytest.approx(paper.objective, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_lexicographic_keeps_the_largest_sets_then_the_smallest_deviation(seed):
    """The lexicographic form: the size objective's optimum a*, then the progress objective with
    a_k >= (1 - tol) a*_k, against the same two stages stated in CVXPY; the size rows are put back
    after (a progress solve after it is a fresh one's)."""
    lifts, numbers, terms = random_progress_case(seed)
    prog = ControlSetProgram(lifts, M, J, "soc", objective="lexicographic")
    largest = prog.solve(*numbers).a
    lex = prog.solve(*numbers, progress=dataclasses.replace(terms, floor_tolerance=0.1))
    assert np.all(lex.a >= 0.9 * largest - 1e-6)
    ref_obj, ref_z, ref_a = reference_progress(lifts, *numbers, terms, floor=0.9 * largest)
    assert lex.objective == pytest.approx(ref_obj, rel=1e-5, abs=1e-6)
    np.testing.assert_allclose(lex.a, ref_a, atol=5e-4)
    again = prog.solve(*numbers, progress=terms)
    fresh = ControlSetProgram(lifts, M, J, "soc", objective="progress").solve(*numbers, progress=terms)
    assert again.objective == pytest.approx(fresh.objective, rel=1e-6, abs=1e-7)
    with pytest.raises(InvalidInput, match="floor_tolerance"):
        dataclasses.replace(terms, floor_tolerance=1.0)


def test_progress_terms_and_settings_are_checked():
    with pytest.raises(InvalidInput, match="must not exceed the weight"):
        ProgressTerms(np.zeros((1, 2, 3)), 0.1, np.array([0.1, 0.1, 0.0]))
    with pytest.raises(InvalidInput, match="objective"):
        DesignSettings(objective="detour")
    with pytest.raises(InvalidInput, match="<= 1"):
        DesignSettings(objective="progress", sense_fraction=0.9, forward_fraction=0.9)
    lifts = random_lifts(0)
    numbers = random_numbers(10, lifts)
    with pytest.raises(InvalidInput, match="objective 'size'"):
        ControlSetProgram(lifts, M, J, "soc").solve(*numbers, progress=ProgressTerms(np.zeros((F, N, 3)), 0.1,
                                                                                      np.zeros(3)))
    with pytest.raises(InvalidInput, match="clarabel"):
        ControlSetProgram(lifts, M, J, "soc", backend="cvxpy", objective="progress")


# -- the realistic head-on at zero lateral offset: either side is as good for the size --------

@pytest.fixture(scope="module")
def head_on_centred():
    data = yaml.safe_load((ROOT / "config" / "scenarios" / "realistic_head_on.yaml").read_text())
    data["intruders"][0]["position"] = [5.0, 0.0, 20.0]      # 40 m ahead: closest in 4 s
    data.setdefault("design", {})["objective"] = "progress"
    return scenario_from_dict(data, ROOT / "config" / "scenarios")


def _design(scenario, side, objective="progress"):
    """One design from the scenario's start with the preferred `side`: (design, the verifier's
    report, the designed mean path's y at ten times over the horizon, m)."""
    from reach_ca.core.sets.ellipsoid import Ellipsoid
    avoider = avoider_for(scenario, measure_model=False)
    settings = dataclasses.replace(avoider.settings.design, objective=objective)
    designer = ControlSetDesigner(avoider.model, avoider.ubar, settings)
    avoider.update_ego(scenario.ego)
    x, cov, psi = avoider.operating_point(avoider.ego)
    initial = Ellipsoid(x, avoider._kappa2 * cov)
    for tr in scenario.tracks:
        avoider.update_track(tr)
    intruders = avoider._predictions(avoider.settings, avoider.ego.stamp, psi, sorted(avoider.tracks))
    goal = ProgressGoal(tuple(scenario.goal), scenario.cruise_speed, side)
    design = designer.design(initial, intruders, goal=goal, max_solves=30)
    tube = ReachTube(avoider.model, initial, design.controls, settings.nodes)
    sep = verify_separation(tube, intruders, settings.separation, 8)
    t = np.linspace(0.5, settings.steps * settings.dt, 10)
    lateral = np.array([(avoider.model.C @ tube.center(tt))[1] for tt in t])
    return design, sep, lateral


@pytest.mark.slow
def test_the_preferred_side_decides_a_centred_head_on_and_stays_safe(head_on_centred):
    """Intruder dead ahead: the designed mean path passes on the side asked for (+1 right: -y
    when flying +x; -1 left: +y), and the verifier finds the tube safe either way."""
    right, sep_r, lat_r = _design(head_on_centred, +1)
    left, sep_l, lat_l = _design(head_on_centred, -1)
    assert sep_r.safe and sep_l.safe
    assert lat_r.min() < -2.0 and lat_r.max() < 0.5
    assert lat_l.max() > 2.0 and lat_l.min() > -0.5


@pytest.mark.slow
def test_the_realistic_head_on_sidesteps_right_once_and_keeps_its_mission():
    """The core loop on the realistic head-on with the progress objective: every plan OK, the
    preferred sense declared on every designed plan and never flipped, and against the flight
    without the avoider: separation kept within 2 separations, never more than 5 m away from the
    goal, and the path to the right of it (-y when flying +x) while avoiding."""
    from reach_ca.core.scenarios.scenario import load_scenario
    from reach_ca.core.sim.closed_loop import FlightSettings, fly
    from reach_ca.core.sim.cost import avoidance_cost
    scenario = load_scenario(ROOT / "config" / "scenarios" / "realistic_head_on.yaml")
    scenario = dataclasses.replace(scenario, settings=dataclasses.replace(scenario.settings, objective="progress"))
    senses = []
    flown = fly(scenario, FlightSettings(avoid=True, duration=12.0),
                on_plan=lambda t, k, p: senses.append(p.sense) if p.source == "designed" else None)
    nominal = fly(scenario, FlightSettings(avoid=False, duration=12.0))
    cost = avoidance_cost(flown.times, flown.ego, flown.intruders, nominal.times, nominal.ego, scenario.goal,
                          scenario.settings.separation)
    assert all(p[1] == "OK" for p in flown.plans)
    assert senses and all(s.startswith("right") for s in senses)
    assert scenario.settings.separation <= cost.closest <= 2 * scenario.settings.separation
    assert cost.away_from_goal <= 5.0
    assert flown.ego[:, 1].min() < -2.0 and flown.ego[:, 1].max() < 0.5
