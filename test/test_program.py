"""The control-set program (docs/math.md section 6): both containment forms, re-solves, infeasibility.

References: an independent CVXPY formulation written here from docs/math.md (no Parameters, hard
separation rows, the containment as ||z_k|| + a_k <= 1), the minimal worst shortfall from its own
small program, and point sampling of U_k against Ubar's quadratic form.
"""

import copy
import dataclasses
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import yaml

import reach_ca
from reach_ca import ControlSetDesigner, load_scenario, predict_intruders
from reach_ca.core.design.program import ControlSetProgram, RowBlock
from reach_ca.core.scenarios.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"
HEAD_ON = SCENARIOS / "head_on.yaml"


# ---------------------------------------------------------------------------------------------
# A small random instance: N steps, m inputs, F phases, J intruders.

N, M, F, J = 4, 2, 2, 2


def random_lifts(seed):
    """Lower block-triangular (N 3, N m) lifts, as the ego's mean depends on past steps only."""
    rng = np.random.default_rng(seed)
    mask = np.kron(np.tril(np.ones((N, N))), np.ones((3, M)))
    return [mask * rng.normal(size=(N * 3, N * M)) for _ in range(F)]


def random_numbers(seed, lifts, slack=0.3):
    """ells (F, N, J, 3), spread (F, N, J, N) (lower triangle), b (F, N, J), mu (N,), smooth.

    b is set so that z0 (||z0_k|| = 0.3) with a0 = 0.5 meets every row with room in [0, slack]:
    feasible, but Ubar itself (z = 0, a = 1) is not, so separation rows bind."""
    rng = np.random.default_rng(seed)
    ells = rng.normal(size=(F, N, J, 3))
    ells /= np.linalg.norm(ells, axis=-1, keepdims=True)
    spread = np.tril(np.ones((N, N)))[None, :, None, :] * rng.uniform(0.2, 1.0, size=(F, N, J, N))
    z0 = rng.normal(size=(N, M))
    z0 *= 0.3 / np.linalg.norm(z0, axis=1, keepdims=True)
    y0 = np.stack([(lift @ z0.reshape(-1)).reshape(N, 3) for lift in lifts])
    lhs = np.einsum("fnjp,fnp->fnj", ells, y0) + spread @ np.full(N, 0.5)
    b = lhs + rng.uniform(0.0, slack, size=lhs.shape)
    return ells, spread, b, rng.uniform(0.5, 1.5, size=N), float(rng.uniform(0.05, 0.3))


def rows(lifts, ells, spread, z, a):
    """Left-hand sides (F, N, J) of the separation rows: ell'(lift z) + sum_{i<=r} c_ri a_i."""
    out = []
    for f, lift in enumerate(lifts):
        y = cp.reshape(lift @ cp.vec(z, order="C"), (N, 3), order="C")
        out.append([cp.sum(cp.multiply(ells[f, :, j], y), axis=1) + np.tril(spread[f, :, j]) @ a
                    for j in range(J)])
    return out


def reference_optimum(lifts, ells, spread, b, mu, smooth):
    """docs/math.md section 6 with hard separation rows, written without Parameters."""
    z, a = cp.Variable((N, M)), cp.Variable(N)
    cons = [cp.norm(z, 2, axis=1) + a <= 1, a >= 0, a <= 1]
    for f, per_j in enumerate(rows(lifts, ells, spread, z, a)):
        cons += [lhs <= b[f, :, j] for j, lhs in enumerate(per_j)]
    obj = mu @ a / N - smooth * cp.norm(z[1:] - z[:-1], "fro")
    prob = cp.Problem(cp.Maximize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return prob.value, z.value, a.value


def minimal_shortfall(lifts, ells, spread, b, lmi_without_sign=False):
    """min over admissible (z, a) of the worst violation max(rows - b, 0). With
    lmi_without_sign, the containment is the bare S-procedure LMI (no a >= 0)."""
    z, a, t = cp.Variable((N, M)), cp.Variable(N), cp.Variable(nonneg=True)
    if lmi_without_sign:
        lam = cp.Variable(N, nonneg=True)
        cons = [a <= 1]
        for k in range(N):
            zk = cp.reshape(z[k], (M, 1), order="C")
            blk = cp.bmat([[cp.reshape(1 - lam[k], (1, 1), order="C"), np.zeros((1, M)), zk.T],
                           [np.zeros((M, 1)), lam[k] * np.eye(M), a[k] * np.eye(M)],
                           [zk, a[k] * np.eye(M), np.eye(M)]])
            cons.append(0.5 * (blk + blk.T) >> 0)
    else:
        cons = [cp.norm(z, 2, axis=1) + a <= 1, a >= 0, a <= 1]
    for f, per_j in enumerate(rows(lifts, ells, spread, z, a)):
        cons += [lhs - t <= b[f, :, j] for j, lhs in enumerate(per_j)]
    prob = cp.Problem(cp.Minimize(t), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return t.value, a.value


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_soc_and_lmi_match_an_independent_formulation(seed):
    lifts = random_lifts(seed)
    numbers = random_numbers(seed + 10, lifts)
    ref_obj, ref_z, ref_a = reference_optimum(lifts, *numbers)
    assert ref_a.min() < 0.99            # separation binds: Ubar itself is not the answer
    for form in ("soc", "lmi"):
        sol = ControlSetProgram(lifts, M, J, form).solve(*numbers)
        assert sol.shortfall < 1e-8
        assert sol.objective == pytest.approx(ref_obj, rel=1e-6, abs=1e-8)
        np.testing.assert_allclose(sol.a, ref_a, atol=2e-4)
        np.testing.assert_allclose(sol.z, ref_z, atol=2e-4)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_assembled_soc_equals_the_cvxpy_statement(seed):
    """The SOC form assembled as Clarabel's matrices (the default) solves the same program as its
    CVXPY statement: same optimum and worst shortfall, feasible or not, on the same object re-solved
    with new numbers (the assembly writes the parametric entries in place)."""
    lifts = random_lifts(seed)
    fast = ControlSetProgram(lifts, M, J, "soc")
    stated = ControlSetProgram(lifts, M, J, "soc", backend="cvxpy")
    assert fast.backend == "clarabel" and stated.backend == "cvxpy"
    feasible, infeasible = random_numbers(seed + 30, lifts), infeasible_instance(seed)[1]
    for numbers in (feasible, infeasible, feasible):
        one, two = fast.solve(*numbers), stated.solve(*numbers)
        assert one.objective == pytest.approx(two.objective, rel=1e-7, abs=1e-9)
        assert one.shortfall == pytest.approx(two.shortfall, rel=1e-6, abs=1e-8)
        np.testing.assert_allclose(one.a, two.a, atol=1e-3)


def fence_rows(lay):
    """A toy constraint family through the builder interface: the ego's mean position offset along
    x at phase 0's last row, times a parametric coefficient, at most a parametric bound."""
    return RowBlock("nonneg", (1,), np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(1),
                    entries={"fence_coef": (np.array([0]), np.array([lay.y[0, -1, 0]]))},
                    slots={"fence": np.array([0])})


def test_a_new_constraint_family_is_one_builder():
    """An extra family added through `extra_rows` constrains the program as the same row written
    into an independent formulation does, and its numbers are rewritten like the built-in ones."""
    lifts = random_lifts(7)
    numbers = random_numbers(17, lifts)
    plain = ControlSetProgram(lifts, M, J).solve(*numbers)
    x_last = lifts[0][(N - 1) * 3]                       # row of lift_0: x offset at the last row
    fence = float(x_last @ plain.z.ravel()) - 0.02          # binding: the plain optimum violates it
    prog = ControlSetProgram(lifts, M, J, extra_rows=(fence_rows,))
    prog.write("fence_coef", [1.0])
    prog.write("fence", [fence])
    sol = prog.solve(*numbers)

    z, a = cp.Variable((N, M)), cp.Variable(N)
    ells, spread, b, mu, smooth = numbers
    cons = [cp.norm(z, 2, axis=1) + a <= 1, a >= 0, a <= 1, x_last @ cp.vec(z, order="C") <= fence]
    for f, per_j in enumerate(rows(lifts, ells, spread, z, a)):
        cons += [lhs <= b[f, :, j] for j, lhs in enumerate(per_j)]
    ref = cp.Problem(cp.Maximize(mu @ a / N - smooth * cp.norm(z[1:] - z[:-1], "fro")), cons)
    ref.solve(solver=cp.CLARABEL)
    assert ref.status == cp.OPTIMAL and ref.value < plain.objective - 1e-5
    assert sol.shortfall < 1e-8
    assert sol.objective == pytest.approx(ref.value, rel=1e-6, abs=1e-8)
    assert float(x_last @ sol.z.ravel()) <= fence + 1e-7
    prog.write("fence", [fence + 1e3])                   # the row made slack again: the plain optimum
    assert prog.solve(*numbers).objective == pytest.approx(plain.objective, rel=1e-7, abs=1e-9)
    with pytest.raises(reach_ca.InvalidInput, match="no parametric entry"):
        prog.write("geofence", [1.0])
    with pytest.raises(reach_ca.InvalidInput, match="'clarabel' backend only"):
        ControlSetProgram(lifts, M, J, backend="cvxpy", extra_rows=(fence_rows,))


def test_backend_choices_are_checked():
    lifts = random_lifts(0)
    with pytest.raises(reach_ca.InvalidInput, match="backend 'clarabel' assembles the SOC form only"):
        ControlSetProgram(lifts, M, J, "lmi", backend="clarabel")
    with pytest.raises(reach_ca.InvalidInput, match="backend: expected one of"):
        ControlSetProgram(lifts, M, J, "soc", backend="osqp")
    with pytest.raises(reach_ca.InvalidInput, match="containment 'lmi' needs 'cvxpy' or 'auto'"):
        reach_ca.DesignSettings(containment="lmi", backend="clarabel")
    ells, spread, b, mu, smooth = random_numbers(1, lifts)
    with pytest.raises(reach_ca.InvalidInput, match="mu"):
        ControlSetProgram(lifts, M, J).solve(ells, spread, b, -mu, smooth)


def test_time_limit_fails_the_solve_and_is_lifted_again():
    lifts = random_lifts(2)
    numbers = random_numbers(12, lifts)
    prog = ControlSetProgram(lifts, M, J)
    with pytest.raises(reach_ca.SolverFailure, match="MaxTime"):
        prog.solve(*numbers, time_limit=1e-9)
    assert prog.solve(*numbers).status == "Solved"


def test_a_failed_fast_solve_is_retried_with_iterative_refinement_and_says_so():
    """The assembled backend solves without iterative refinement; a solve that ends badly is
    retried once with it, and the status reports the retry (never a silent second answer)."""
    lifts = random_lifts(1)
    numbers = random_numbers(11, lifts)
    prog = ControlSetProgram(lifts, M, J)
    expected = prog.solve(*numbers)
    real = prog._impl.solver

    class FirstSolveFails:
        calls, refine = 0, []

        def update(self, **kw):
            if "settings" in kw:
                self.refine.append(kw["settings"].iterative_refinement_enable)
            real.update(**kw)

        def solve(self):
            self.calls += 1
            result = real.solve()
            if self.calls == 1:
                return dataclasses.make_dataclass("R", ["status"])("InsufficientProgress")
            return result

    prog._impl.solver = stub = FirstSolveFails()
    sol = prog.solve(*numbers)
    assert stub.refine == [False, True]
    assert sol.status == "Solved (retried with iterative refinement after InsufficientProgress)"
    assert sol.objective == pytest.approx(expected.objective, rel=1e-8)


def test_spread_above_the_diagonal_is_ignored():
    """spread[f, r, j, i] for i > r (a step that has not started at row r) must not matter."""
    lifts = random_lifts(3)
    ells, spread, b, mu, smooth = random_numbers(13, lifts)
    prog = ControlSetProgram(lifts, M, J)
    clean = prog.solve(ells, spread, b, mu, smooth)
    junk = spread + np.triu(np.full((N, N), 50.0), 1)[None, :, None, :]
    dirty = prog.solve(ells, junk, b, mu, smooth)
    assert dirty.objective == pytest.approx(clean.objective, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(dirty.a, clean.a, atol=1e-7)


def test_resolving_with_new_numbers_equals_a_fresh_program():
    lifts = random_lifts(4)
    first, second = random_numbers(20, lifts), random_numbers(21, lifts, slack=0.1)
    prog = ControlSetProgram(lifts, M, J)
    one = prog.solve(*first)
    two = prog.solve(*second, warm=(one.z, one.a))
    fresh = ControlSetProgram(lifts, M, J).solve(*second)
    assert abs(one.objective - two.objective) > 1e-3        # the numbers really changed the answer
    assert two.objective == pytest.approx(fresh.objective, rel=1e-8, abs=1e-10)
    np.testing.assert_allclose(two.a, fresh.a, atol=1e-6)
    np.testing.assert_allclose(two.z, fresh.z, atol=1e-6)
    again = prog.solve(*first)                               # and back: no memory of `second`
    assert again.objective == pytest.approx(one.objective, rel=1e-8, abs=1e-10)


def infeasible_instance(seed):
    lifts = random_lifts(seed)
    ells, spread, b, mu, smooth = random_numbers(seed + 20, lifts)
    return lifts, (ells, spread, b - 2.0, mu, smooth)


def test_infeasible_rows_are_met_up_to_the_reported_slack():
    """No admissible tube meets every row: both forms report the same shortfall, never below the
    smallest achievable worst violation (computed by its own program), with slack <= shortfall
    on every row, and the LMI's raw a (not the clipped copy in the solution) stays >= 0."""
    lifts, numbers = infeasible_instance(5)
    t_star, _ = minimal_shortfall(lifts, *numbers[:3])
    assert t_star > 0.1
    sols = {}
    for form in ("soc", "lmi"):
        prog = ControlSetProgram(lifts, M, J, form)
        sols[form] = sol = prog.solve(*numbers)
        assert sol.shortfall >= t_star - 1e-7
        assert sol.slack.max() == pytest.approx(sol.shortfall, rel=1e-6, abs=1e-8)
        assert sol.raw_a.min() >= -1e-6
        # the rows really hold with these slacks
        lhs = np.array([[r.value for r in per_j] for per_j in rows(lifts, numbers[0], numbers[1],
                                                                    sol.z, sol.a)])
        assert np.all(lhs.transpose(0, 2, 1) - sol.slack <= numbers[2] + 1e-6)
    assert sols["lmi"].shortfall == pytest.approx(sols["soc"].shortfall, rel=1e-6)


def test_infeasible_shortfall_is_the_minimal_worst_violation():
    lifts, numbers = infeasible_instance(5)
    t_star, _ = minimal_shortfall(lifts, *numbers[:3])
    sol = ControlSetProgram(lifts, M, J).solve(*numbers)
    assert sol.shortfall == pytest.approx(t_star, rel=1e-5, abs=1e-8)


def test_lmi_without_a_nonnegative_would_be_wrong():
    """docs/math.md section 6: the LMI sees a_k only through a_k I. Its block with z = 0, a = -0.5 and
    lambda = a^2 is PSD, and on an infeasible instance the bare LMI buys a smaller shortfall with
    negative a, which the program (a >= 0 kept) must not do."""
    a, lam = -0.5, 0.25
    blk = np.block([[np.array([[1 - lam]]), np.zeros((1, M)), np.zeros((1, M))],
                    [np.zeros((M, 1)), lam * np.eye(M), a * np.eye(M)],
                    [np.zeros((M, 1)), a * np.eye(M), np.eye(M)]])
    assert np.linalg.eigvalsh(blk).min() >= -1e-12
    lifts, numbers = infeasible_instance(6)
    t_right, _ = minimal_shortfall(lifts, *numbers[:3])
    t_wrong, a_wrong = minimal_shortfall(lifts, *numbers[:3], lmi_without_sign=True)
    assert a_wrong.min() < -0.1 and t_wrong < t_right - 1e-3
    prog = ControlSetProgram(lifts, M, J, "lmi")
    sol = prog.solve(*numbers)
    assert sol.shortfall >= t_right - 1e-7
    assert sol.raw_a.min() >= -1e-6


# ---------------------------------------------------------------------------------------------
# The head-on scenario.

@pytest.fixture(scope="module")
def head_on():
    return load_scenario(HEAD_ON)


@pytest.fixture(scope="module")
def head_on_intruders(head_on):
    return predict_intruders(head_on)


def normalised(scenario, controls):
    """z_k = L^-1 (q_k - cbar), L L' = Mbar, and a_k."""
    lm = np.linalg.cholesky(scenario.control_bound.shape)
    return np.linalg.solve(lm, (controls.centers - scenario.control_bound.center).T).T, controls.a


@pytest.mark.parametrize("mode", ["fixed", "refine"])
def test_soc_and_lmi_give_the_same_head_on_design(head_on, head_on_intruders, mode):
    out = {}
    for form in ("soc", "lmi"):
        settings = dataclasses.replace(head_on.settings, containment=form, directions=mode)
        designer = ControlSetDesigner(head_on.model, head_on.control_bound, settings)
        out[form] = designer.design(head_on.ego_initial, head_on_intruders)
    soc, lmi = out["soc"], out["lmi"]
    assert soc.feasible and lmi.feasible
    assert lmi.objective == pytest.approx(soc.objective, rel=1e-7)
    z_s, a_s = normalised(head_on, soc.controls)
    z_l, a_l = normalised(head_on, lmi.controls)
    np.testing.assert_allclose(a_l, a_s, atol=5e-5)
    np.testing.assert_allclose(z_l, z_s, atol=5e-5)


def test_designed_sets_lie_in_ubar_and_touch_it(head_on, head_on_intruders):
    """SOC containment is exact: every point of U_k = E(q_k, alpha_k Mbar) is in Ubar, and the
    farthest one (in Ubar's metric, at distance ||z_k|| + a_k from cbar) is on Ubar's boundary
    when ||z_k|| + a_k = 1: the designed sets are as large as containment allows, not shrunk
    by a conservative inclusion."""
    design = ControlSetDesigner(head_on.model, head_on.control_bound, head_on.settings).design(
        head_on.ego_initial, head_on_intruders)
    ubar = head_on.control_bound
    mbar, cbar = ubar.shape, ubar.center
    rng = np.random.default_rng(0)
    w = rng.normal(size=(4000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    ev, evec = np.linalg.eigh(mbar)
    root = evec * np.sqrt(ev)                                  # root root' = Mbar

    def ubar_norm(u):
        d = u - cbar
        return np.sqrt(np.einsum("ki,ki->k", d, np.linalg.solve(mbar, d.T).T))

    touched = 0
    for k in range(design.controls.steps):
        q, alpha = design.controls.centers[k], design.controls.alpha[k]
        pts = q + np.sqrt(alpha) * w @ root.T                  # boundary of U_k
        assert ubar_norm(pts).max() <= 1.0 + 1e-6
        # The farthest point of U_k from cbar in Ubar's metric, in closed form:
        dvec = np.linalg.solve(mbar, q - cbar)
        far = q + (np.sqrt(alpha) * mbar @ dvec / np.sqrt(dvec @ mbar @ dvec) if np.any(dvec) else
                   np.sqrt(alpha) * root[:, 0])
        r = ubar_norm(far[None])[0]
        assert r <= 1.0 + 1e-6
        assert ubar_norm(pts).max() <= r + 1e-9            # it is the farthest
        z_norm = np.linalg.norm(np.linalg.solve(np.linalg.cholesky(mbar), q - cbar))
        assert r == pytest.approx(z_norm + np.sqrt(alpha), abs=1e-9)
        touched += r > 1.0 - 1e-6
    assert touched >= 1                                    # the containment is active
    # Both regimes occur: sets shrunk by the encounter (touching through an offset centre) and
    # sets equal to Ubar.
    assert design.controls.alpha.min() < 0.5
    assert design.controls.alpha.max() == pytest.approx(1.0, abs=1e-6)


def test_designer_resolve_equals_a_fresh_designer(head_on, head_on_intruders):
    """One designer (one built program) for two encounters gives what two fresh ones give."""
    data = yaml.safe_load(HEAD_ON.read_text())
    other = copy.deepcopy(data)
    other["intruders"][0]["position"] = [1.2, 0.9, 0.1]
    other["intruders"][0]["velocity"] = [-0.25, -0.05, 0.0]
    second = scenario_from_dict(other, SCENARIOS)
    second_intruders = predict_intruders(second)
    shared = ControlSetDesigner(head_on.model, head_on.control_bound, head_on.settings)
    d1 = shared.design(head_on.ego_initial, head_on_intruders)
    program = shared.program(1)
    d2 = shared.design(second.ego_initial, second_intruders)
    assert shared.program(1) is program                        # not rebuilt
    fresh = ControlSetDesigner(second.model, second.control_bound, second.settings).design(
        second.ego_initial, second_intruders)
    assert abs(d1.objective - d2.objective) > 1e-3
    assert d2.objective == pytest.approx(fresh.objective, rel=1e-8)
    np.testing.assert_allclose(d2.controls.alpha, fresh.controls.alpha, atol=1e-6)
    np.testing.assert_allclose(*(normalised(second, d.controls)[0] for d in (d2, fresh)), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Infeasible encounters.

def _intruder_on_ego(data):
    data["intruders"][0]["position"] = list(data["ego"]["position"])
    data["intruders"][0]["velocity"] = list(data["ego"]["velocity"])


def _tiny_bound(data):
    data["control_bound"]["semi_axes"] = [1e-4, 3e-8, 3e-8]


@pytest.mark.parametrize("mutate", [_intruder_on_ego, _tiny_bound], ids=["intruder_on_ego", "tiny_bound"])
def test_infeasible_scenario_is_reported_unsafe(mutate):
    data = yaml.safe_load(HEAD_ON.read_text())
    mutate(data)
    scenario = scenario_from_dict(data, SCENARIOS)
    report = reach_ca.design(scenario, nonlinear_samples=0, samples_per_step=4)
    d = report.design
    assert d.shortfall > 0.1 and not d.feasible
    assert report.status == "unsafe"
    assert report.verified_margin < -0.1
    # The rows are met up to the slack: the worst planned margin is buffer - shortfall.
    assert d.planned_margin.min() == pytest.approx(scenario.settings.buffer - d.shortfall, abs=1e-6)
    assert report.to_dict()["status"] == "unsafe"
