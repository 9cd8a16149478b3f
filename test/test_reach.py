"""ReachTube's support function (docs/math.md section 4) against computations that do not use it.

References used here, none of them from reach_ca.core.tubes.reach:
- brute force: trajectories of x' = A x + B u simulated with the exact zero-order-hold step
  (scipy expm of the augmented matrix [[A, B], [0, 0]] h) on a fine sub-grid, starting on the
  boundary of X0 and with inputs on the boundary of U_k; one trajectory per direction is the
  best piecewise-constant input for l'x(t) (for each sub-interval [s0, s1] the input maximises
  l'Phi(t - s1) G(s1 - s0) u over U_k: u = q_k + a_k Mbar v / sqrt(v'Mbar v), v = G'Phi'l), the
  others are random. Every admissible trajectory gives l'x(t) <= rho(l | R(t)); the best one
  reaches it up to the sub-grid's O(h^2) loss.
- the spread integral with scipy.integrate.quad (adaptive) step by step;
- the centre with solve_ivp;
- Gauss-Legendre written out here with expm at every node (the code must be that quadrature).
Models: the hover model, the double integrator and a damped oscillator (not nilpotent, so the
code's semigroup products Phi(dt)^d carry real rounding).
"""

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid, tight_external_ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel, constant_velocity_model, quadrotor_hover_model
from reach_ca.core.tubes.reach import ReachTube

DT, STEPS = 0.25, 8
HORIZON = DT * STEPS


def factor(m):
    """F with F F' = M (M symmetric PSD)."""
    w, v = np.linalg.eigh(m)
    return v * np.sqrt(np.maximum(w, 0.0))


def unit(rng, k, n):
    u = rng.normal(size=(k, n))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def zoh(a, b, h):
    """Exact step of length h: (expm(A h), int_0^h expm(A s) B ds) from the augmented matrix."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b
    e = expm(aug * h)
    return e[:n, :n], e[:n, n:]


def correlated(rng, scales):
    """S C S with C a random correlation-like PD matrix: non-diagonal, units from `scales`."""
    n = len(scales)
    f = rng.normal(size=(n, n))
    c = f @ f.T / n + 0.3 * np.eye(n)
    d = 1.0 / np.sqrt(np.diag(c))
    return np.diag(scales) @ (d[:, None] * c * d[None, :]) @ np.diag(scales)


def make_case(name, seed=0):
    """A model, initial set and control tube with non-diagonal shapes, nonzero centres, and
    alpha in [0, 1] including the extremes 0 and 1."""
    rng = np.random.default_rng(seed)
    if name == "hover":
        model = quadrotor_hover_model(0.5, np.diag([2.3e-3, 2.3e-3, 4.0e-3]), 9.81)
        mbar = correlated(rng, [0.1, 3e-5, 3e-5])
        m0 = correlated(rng, [0.05] * 3 + [0.01] * 3 + [1e-3] * 2 + [1e-4] * 2)
        c0 = rng.normal(size=10) * np.array([1, 1, 1, 0.2, 0.2, 0.2, 1e-3, 1e-3, 1e-4, 1e-4])
    elif name == "oscillator":
        # Not nilpotent (the vehicle models are): lightly damped modes, so Phi(d dt) = Phi(dt)^d
        # and every quadrature node carry real rounding and curvature.
        n, m = 4, 2
        s = rng.normal(size=(n, n))
        k = rng.normal(size=(n, n))
        model = LinearModel(-(s @ s.T) / (4 * n) - 0.05 * np.eye(n) + 2.0 * (k - k.T), rng.normal(size=(n, m)))
        mbar = correlated(rng, [0.5, 0.2])
        m0 = correlated(rng, [0.1] * n)
        c0 = rng.normal(size=n)
    else:
        model = constant_velocity_model(3)
        mbar = correlated(rng, [0.3, 0.2, 0.1])
        m0 = correlated(rng, [0.05] * 3 + [0.02] * 3)
        c0 = rng.normal(size=6)
    lm = np.linalg.cholesky(mbar)
    z = unit(rng, STEPS, model.m) * rng.uniform(0.0, 0.7, size=(STEPS, 1))
    alpha = rng.uniform(0.0, 1.0, size=STEPS)
    alpha[1], alpha[4] = 0.0, 1.0
    cbar = rng.normal(size=model.m) * np.sqrt(np.diag(mbar))
    controls = ControlTube(DT, cbar + z @ lm.T, alpha, mbar)
    return model, Ellipsoid(c0, m0), controls


def sub_intervals(t, sub):
    """[(step i, s0, s1)] covering [0, t]: every started step split into `sub` pieces."""
    k = int(np.floor(t / DT + 1e-12))
    out = []
    for i in range(min(k + 1, STEPS)):
        end = min((i + 1) * DT, t)
        if end - i * DT <= 1e-12:
            continue
        edges = np.linspace(i * DT, end, sub + 1)
        out += [(i, a, b) for a, b in zip(edges[:-1], edges[1:])]
    return out


def simulate(model, initial, controls, t, ls, extra=200, sub=40, seed=1):
    """x(t) for len(ls) trajectories that maximise l'x(t) (one per row of ls) followed by `extra`
    random boundary trajectories. Returns (len(ls) + extra, n)."""
    rng = np.random.default_rng(seed)
    a_mat, b_mat = model.A, model.B
    f0, fu = factor(initial.shape), factor(controls.shape)
    d = len(ls)
    g = ls @ expm(a_mat * t)                                  # rows (Phi(t)' l)'
    gm = g @ initial.shape
    x = np.vstack([initial.center + gm / np.sqrt(np.sum(gm * g, axis=1, keepdims=True)),
                   initial.center + unit(rng, extra, model.n) @ f0.T])
    steps_cache = {}
    pieces = sub_intervals(t, sub)

    def step(h):
        key = round(h, 13)
        if key not in steps_cache:
            steps_cache[key] = zoh(a_mat, b_mat, h)
        return steps_cache[key]

    # Phi(t - s1) for every piece, backwards from the last: Phi(tau + h) = Phi(tau) Phi(h).
    to_go = [np.eye(model.n)]
    for _, s0, s1 in pieces[:0:-1]:
        to_go.append(to_go[-1] @ step(s1 - s0)[0])
    to_go = to_go[::-1]
    for (i, s0, s1), phi_to_go in zip(pieces, to_go):
        ph, gh = step(s1 - s0)
        w = unit(rng, d + extra, model.m)
        v = ls @ phi_to_go @ gh @ fu                            # (F' G' Phi(t - s1)' l)'
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        w[:d] = np.where(nv > 0, v / np.where(nv > 0, nv, 1.0), w[:d])
        u = controls.centers[i] + controls.a[i] * w @ fu.T
        x = x @ ph.T + u @ gh.T
    return x


def exact_parts(model, initial, controls, l, t):
    """(closed-form part, spread part) of rho(l | R(t)) by expm and adaptive quadrature:
    l'Phi(t)c0 + sqrt(l'Phi M0 Phi'l) + sum_i l'Phi(t - s1) G(s1 - s0) q_i, and
    sum_i a_i int_{s0}^{s1} sqrt(l'Phi(t-s) B Mbar B'Phi(t-s)'l) ds."""
    g = expm(model.A * t).T @ l
    closed = g @ initial.center + np.sqrt(g @ initial.shape @ g)
    spread = 0.0
    fu = factor(controls.shape)
    for i in range(STEPS):
        s0, s1 = i * DT, min((i + 1) * DT, t)
        if s1 - s0 <= 1e-12:
            break
        _, gh = zoh(model.A, model.B, s1 - s0)
        closed += l @ expm(model.A * (t - s1)) @ gh @ controls.centers[i]

        def integrand(s):
            return np.linalg.norm(fu.T @ model.B.T @ expm(model.A * (t - s)).T @ l)

        val, err = quad(integrand, s0, s1, epsabs=0.0, epsrel=1e-13, limit=400)
        spread += controls.a[i] * val
    return closed, spread


# Times inside steps (not only grid points), near a grid point from either side, and the ends.
TIMES = [0.1, 0.37, 1.0 - 1e-6, 1.0 + 1e-6, 1.6182, HORIZON]


@pytest.mark.parametrize("name", ["hover", "constant_velocity", "oscillator"])
@pytest.mark.parametrize("t", TIMES)
def test_support_bounds_and_is_attained_by_simulated_trajectories(name, t):
    model, initial, controls = make_case(name)
    tube = ReachTube(model, initial, controls)
    rng = np.random.default_rng(int(t * 1e4))
    # Position directions (what the program and the verifier use): the integrand
    # ||Mbar^1/2 B'Phi(tau)'l|| is tau times a smooth positive function, the quadrature is at
    # rounding level and the bound is tight. Random state-space directions: the integrand can come
    # close to a kink (one component crossing zero while the others are small), where 8 nodes
    # are good to about 1e-4 of the set's width (test_quadrature_converges_even_near_a_kink).
    pos = unit(rng, 4, 3) @ model.C
    state = unit(rng, 4, model.n)
    ls = np.vstack([pos, state])
    x = simulate(model, initial, controls, t, ls)
    sampled = x @ ls.T                                       # (trajectories, directions)
    support = tube.support(ls, t)
    width = support - ls @ tube.center(t)                    # the set's half extent along l
    assert np.all(width > 0)
    over_tol = np.r_[np.full(4, 1e-9), np.full(4, 1e-4)] * width + 1e-13
    # The sub-grid loss grows with how fast B'Phi(t - s)'l turns: h^2 omega^2 for the oscillator.
    gap_pos = 1e-4 if name == "oscillator" else 2e-6
    gap_tol = np.r_[np.full(4, gap_pos), np.full(4, 1e-4)] * width + 1e-13
    assert np.all(sampled.max(axis=0) - support <= over_tol)
    # The best trajectory for each direction reaches the support up to the sub-grid loss (and
    # the quadrature), and the random ones stay strictly inside.
    own = sampled[np.arange(len(ls)), np.arange(len(ls))]
    assert np.all(support - own <= gap_tol)
    assert np.all(sampled[len(ls):].max(axis=0) < support - 1e-3 * width)


def gauss_legendre_spread(model, controls, l, t, nodes):
    """sum_i a_i * (n-node Gauss-Legendre of the spread integrand on [s0, min(s1, t)]), with
    expm evaluated at every node: what the quadrature should give, without the code's semigroup
    and caching."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    fu = factor(controls.shape)
    total = 0.0
    for i in range(STEPS):
        s0, s1 = i * DT, min((i + 1) * DT, t)
        if s1 - s0 <= 1e-12:
            break
        ss = s0 + 0.5 * (x + 1.0) * (s1 - s0)
        vals = [np.linalg.norm(fu.T @ model.B.T @ expm(model.A * (t - s)).T @ l) for s in ss]
        total += controls.a[i] * 0.5 * (s1 - s0) * np.dot(w, vals)
    return total


@pytest.mark.parametrize("name", ["hover", "constant_velocity", "oscillator"])
@pytest.mark.parametrize("t", [0.75, 1.3, HORIZON])
def test_spread_integral_matches_adaptive_quadrature(name, t):
    model, initial, controls = make_case(name, seed=3)
    l = model.C.T @ np.array([0.6, -0.48, 0.64])
    closed, spread = exact_parts(model, initial, controls, l, t)
    assert spread > 0
    errors = []
    for nodes in (1, 2, 4, 8):
        got = ReachTube(model, initial, controls, nodes=nodes).support(l, t) - closed
        # the code is n-node Gauss-Legendre exactly (to rounding) ...
        assert got == pytest.approx(gauss_legendre_spread(model, controls, l, t, nodes), rel=1e-11)
        errors.append(abs(got - spread) / spread)
    # ... and that is close to the adaptive integral, closer with more nodes. For the vehicle models
    # and a position direction the integrand is tau times a smooth positive function (8 nodes: at
    # rounding level); the oscillator's integrand dips to a quarter of its size inside a step
    # (seed 3, t = 2 s), where 8 nodes are good to 4e-7.
    assert errors[-1] < (1e-6 if name == "oscillator" else 1e-9)
    if name != "constant_velocity":   # there the integrand is exactly linear in s: 1 node is exact
        assert errors[0] > errors[1] > errors[2] > errors[3]


def test_quadrature_converges_even_near_a_kink():
    """A state-space direction mixing z and vz: the thrust component (l_z tau + l_vz)/m of
    B'Phi(tau)'l crosses zero at tau = 0.37 s (mid-step), where the small rate components leave
    a near-kink a few ms wide. Gauss-Legendre with 8 nodes is then good to about 4e-5 relative,
    not to rounding; the error still goes to zero as nodes are added."""
    model, initial, controls = make_case("hover", seed=0)
    t = 1.3
    l = np.zeros(model.n)
    l[2], l[5], l[8], l[9] = 1.0, -0.37, 0.05, -0.03
    closed, spread = exact_parts(model, initial, controls, l, t)
    errs = [abs(ReachTube(model, initial, controls, nodes=n).support(l, t) - closed - spread) / spread
            for n in (2, 8, 16, 64)]
    assert errs[1] < 1e-4
    assert errs[3] < 1e-6
    assert errs[3] < errs[2] / 30 and errs[2] < errs[0] / 10


@pytest.mark.parametrize("name", ["hover", "constant_velocity", "oscillator"])
def test_center_matches_ode_integration(name):
    model, initial, controls = make_case(name, seed=5)
    tube = ReachTube(model, initial, controls)
    x = initial.center.copy()
    got, want = [], []
    rng = np.random.default_rng(2)
    for i in range(STEPS):
        q = controls.centers[i]
        ts = np.sort(np.r_[rng.uniform(i * DT, (i + 1) * DT, size=2), (i + 1) * DT])
        sol = solve_ivp(lambda s, y, q=q: model.A @ y + model.B @ q, (i * DT, (i + 1) * DT), x,
                        method="DOP853", t_eval=ts, rtol=1e-12, atol=1e-14)
        for j, s in enumerate(ts):
            got.append(tube.center(s))
            want.append(sol.y[:, j])
        x = sol.y[:, -1]
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(axis=0) + 1e-12
    assert np.all(np.abs(got - want) <= 1e-9 * scale)


@pytest.mark.parametrize("name", ["hover", "constant_velocity", "oscillator"])
@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, 1.6182, HORIZON])
def test_set_at_support_equals_support(name, t):
    """Two code paths (affine coefficients vs stacked Minkowski sum) for the same number."""
    model, initial, controls = make_case(name, seed=7)
    tube = ReachTube(model, initial, controls)
    rng = np.random.default_rng(3)
    ls = unit(rng, 50, model.n)
    np.testing.assert_allclose(tube.set_at(t).support(ls), tube.support(ls, t), rtol=1e-10, atol=1e-12)
    ells = unit(rng, 50, 3)
    pos = tube.set_at(t, rows=model.C)
    np.testing.assert_allclose(pos.support(ells), tube.support(ells @ model.C, t), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(pos.center, model.C @ tube.center(t), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("t", [0.0, 0.37, 1.0, HORIZON])
def test_proportional_input_terms_are_merged_exactly(t):
    """Under an isotropic bound every input term of a constant-velocity model's position set is a
    multiple of I, so the stacked set has two terms (initial set, one merged input term) and
    the same support as the unmerged affine formula."""
    model = constant_velocity_model(3)
    rng = np.random.default_rng(5)
    initial = Ellipsoid(rng.normal(size=6), correlated(rng, np.r_[[0.1] * 3, [0.02] * 3]))
    controls = ControlTube(DT, rng.normal(size=(STEPS, 3)), rng.uniform(0, 1, STEPS), 0.04 * np.eye(3))
    tube = ReachTube(model, initial, controls)
    pos = tube.set_at(t, rows=model.C)
    assert pos.shapes.shape[0] == 2
    ells = unit(rng, 50, 3)
    np.testing.assert_allclose(pos.support(ells), tube.support(ells @ model.C, t), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", ["hover", "constant_velocity"])
@pytest.mark.parametrize("t", [0.37, 1.3, HORIZON])
def test_tight_external_ellipsoid_touches_along_l_and_holds_the_trajectories(name, t):
    model, initial, controls = make_case(name, seed=9)
    tube = ReachTube(model, initial, controls)
    rng = np.random.default_rng(4)
    ell = np.array([0.36, 0.48, 0.8])
    pos_set = tube.set_at(t, rows=model.C)
    outer = tight_external_ellipsoid(pos_set, ell)
    assert outer.support(ell) == pytest.approx(pos_set.support(ell), rel=1e-9)
    dirs = unit(rng, 400, 3)
    assert np.all(outer.support(dirs) >= pos_set.support(dirs) - 1e-10 * np.abs(pos_set.support(dirs)).max())
    # Trajectories (positions at t): the best ones along ell, -ell and a perpendicular direction,
    # then random ones.
    perp = np.array([0.8, -0.6, 0.0])
    x = simulate(model, initial, controls, t, np.stack([ell, -ell, perp]) @ model.C, extra=300)
    p = x @ model.C.T - outer.center
    norm2 = np.einsum("ki,ki->k", p, np.linalg.solve(outer.shape, p.T).T)
    assert np.all(norm2 <= 1.0 + 1e-6)
    # It touches at the extreme points along ell and -ell (the summands are symmetric), not
    # elsewhere: the extreme point along a perpendicular direction is strictly inside.
    assert norm2[0] >= 1.0 - 1e-5 and norm2[1] >= 1.0 - 1e-5
    assert norm2[2] < 0.99


@pytest.mark.parametrize("name", ["hover", "constant_velocity", "oscillator"])
def test_support_over_an_array_of_times_equals_the_scalar_form(name):
    """support(L, times) (T, k) row t is support(L, times[t]); grid and off-grid times mixed, so
    several phases share a call; the scalar-direction and scalar-time forms keep their shapes."""
    model, initial, controls = make_case(name, seed=11)
    tube = ReachTube(model, initial, controls)
    rng = np.random.default_rng(4)
    ls = unit(rng, 7, model.n)
    dt = controls.dt
    times = np.array([0.0, 0.37, dt, 3 * dt + 0.37 - dt, 2 * dt, HORIZON, 0.37 + dt])
    got = tube.support(ls, times)
    assert got.shape == (len(times), len(ls))
    want = np.stack([tube.support(ls, t) for t in times])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(tube.support(ls[0], times), want[:, 0], rtol=1e-13, atol=1e-13)
    assert isinstance(tube.support(ls[0], 0.37), float)
    assert tube.support(ls, 0.37).shape == (len(ls),)
    with pytest.raises(InvalidInput, match="outside"):
        tube.support(ls, np.array([0.1, HORIZON + 1.0]))
