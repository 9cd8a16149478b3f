"""Ellipsoids and their sums, checked against sampled sets and direct linear algebra.

An ellipsoid E(c, M) is sampled as c + L u with L L' = M (L from an eigendecomposition, so
rank-deficient M is fine) and u on the unit sphere; support values are never taken from the code
under test when they serve as the reference.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from reach_ca.core.sets.ellipsoid import Ellipsoid, EllipsoidSum, tight_external_ellipsoid
from reach_ca.core.base.errors import InvalidInput


def factor(m):
    """L (n, n) with L L' = M, for symmetric PSD M of any rank.

    Eigenvalues below 1e-12 of the largest are rounding of an exact zero (M = F F' with F of low
    rank): they are set to zero, so L's columns for them are exactly zero.
    """
    w, v = np.linalg.eigh(m)
    w = np.where(w > 1e-12 * max(w[-1], 0.0), w, 0.0)
    return v * np.sqrt(w)


def relative_boundary(rng, k, lf):
    """k points L u on the relative boundary of E(0, L L'): u a unit vector in the span L acts on."""
    u = rng.normal(size=(k, lf.shape[1])) * np.any(lf != 0, axis=0)
    return (u / np.linalg.norm(u, axis=1, keepdims=True)) @ lf.T


def sphere(rng, k, n):
    u = rng.normal(size=(k, n))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def ball(rng, k, n):
    return sphere(rng, k, n) * rng.uniform(size=(k, 1)) ** (1.0 / n)


def psd(rng, n, rank, scale=1.0):
    f = rng.normal(scale=scale, size=(n, rank))
    return f @ f.T


# Shapes: full rank, rank-deficient, and the point (rank 0), in 2-D and 3-D.
CASES = [(2, 2), (2, 1), (2, 0), (3, 3), (3, 2), (3, 1), (3, 0)]


# (a) support of one ellipsoid ------------------------------------------------------------------

@pytest.mark.parametrize("n, rank", CASES)
def test_ellipsoid_support_matches_sampled_boundary(n, rank):
    rng = np.random.default_rng(100 * n + rank)
    c, m = rng.normal(size=n), psd(rng, n, rank, scale=2.0)
    e = Ellipsoid(c, m)
    pts = c + sphere(rng, 100_000, n) @ factor(m).T
    ls = sphere(rng, 25, n) * rng.uniform(0.5, 3.0, size=(25, 1))
    sampled = (ls @ pts.T).max(axis=1)
    rho = e.support(ls)
    width = np.linalg.norm(ls @ factor(m), axis=1)  # max of l'L u over the sphere, up to sampling
    assert np.all(sampled <= rho + 1e-12 * (1 + np.abs(rho)))
    assert np.all(rho - sampled <= 1e-3 * width + 1e-12 * (1 + np.abs(rho)))
    assert isinstance(e.support(ls[0]), float) and e.support(ls[0]) == pytest.approx(rho[0], rel=1e-15)
    if rank == 0:
        np.testing.assert_allclose(rho, ls @ c, rtol=1e-14)


@pytest.mark.parametrize("n, rank", CASES)
def test_ellipsoid_contains_interior_not_exterior(n, rank):
    rng = np.random.default_rng(7 + n + rank)
    c, m = rng.normal(size=n), psd(rng, n, rank)
    e = Ellipsoid(c, m)
    lf = factor(m)
    assert np.all(e.contains(c + 0.999 * ball(rng, 500, n) @ lf.T))
    if rank > 0:
        edge = relative_boundary(rng, 500, lf)
        assert np.all(e.contains(c + 0.999 * edge))
        assert not np.any(e.contains(c + 1.01 * edge))
    if rank < n:  # a step off the affine hull of a flat ellipsoid leaves the set
        normal = np.linalg.eigh(m)[1][:, 0]
        assert not e.contains(c + 1e-6 * normal)


def test_project_and_scale_follow_the_support_function():
    rng = np.random.default_rng(5)
    e = Ellipsoid(rng.normal(size=4), psd(rng, 4, 3))
    rows = rng.normal(size=(2, 4))
    ls = sphere(rng, 50, 2)
    np.testing.assert_allclose(e.project(rows).support(ls), e.support(ls @ rows), rtol=1e-12)
    ls4 = sphere(rng, 50, 4)
    scaled = e.scaled(0.3)
    np.testing.assert_allclose(scaled.support(ls4) - ls4 @ e.center, 0.3 * (e.support(ls4) - ls4 @ e.center),
                               rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(e.as_sum().support(ls4), e.support(ls4), rtol=1e-14)
    outline = Ellipsoid([1.0, 2.0], np.diag([4.0, 1.0])).boundary_2d(33)
    np.testing.assert_allclose((outline[:, 0] - 1) ** 2 / 4 + (outline[:, 1] - 2) ** 2, 1.0, rtol=1e-12)


# (b) sums --------------------------------------------------------------------------------------

def random_sum(rng, n, ranks, weights):
    shapes = np.stack([psd(rng, n, r) for r in ranks])
    return EllipsoidSum(rng.normal(size=n), shapes, np.asarray(weights, dtype=float))


SUMS = [(2, (2, 1, 0), (1.0, 0.5, 2.0)), (3, (3, 2, 1), (0.7, 1.3, 0.0)), (3, (1, 1, 1), (1.0, 1.0, 1.0))]


@pytest.mark.parametrize("n, ranks, weights", SUMS)
def test_sum_support_matches_sampled_minkowski_sum(n, ranks, weights):
    rng = np.random.default_rng(sum(ranks) + n)
    s = random_sum(rng, n, ranks, weights)
    ls = sphere(rng, 25, n)
    # The max of l'x over {c + sum_p y_p : y_p in samples_p} separates into the sum of per-summand
    # maxima, so this is the max over all 100_000^P sums of sampled boundary points.
    sampled = ls @ s.center
    width = np.zeros(len(ls))
    for q, w in zip(s.shapes, s.weights):
        y = w * sphere(rng, 100_000, n) @ factor(q).T
        sampled = sampled + (ls @ y.T).max(axis=1)
        width += w * np.linalg.norm(ls @ factor(q), axis=1)
    rho = s.support(ls)
    assert np.all(sampled <= rho + 1e-12 * (1 + np.abs(rho)))
    assert np.all(rho - sampled <= 1e-3 * width + 1e-12 * (1 + np.abs(rho)))


@pytest.mark.parametrize("n, ranks, weights", SUMS)
def test_support_point_attains_support_and_lies_in_the_set(n, ranks, weights):
    rng = np.random.default_rng(3 * n + len(ranks))
    s = random_sum(rng, n, ranks, weights)
    ls = sphere(rng, 40, n)
    # Include directions that a degenerate summand annihilates.
    for q in s.shapes:
        w, v = np.linalg.eigh(q)
        if w[0] < 1e-12:
            ls = np.vstack([ls, v[:, 0]])
    pts = s.support_point(ls)
    np.testing.assert_allclose(np.einsum("ki,ki->k", ls[:40], pts[:40]), s.support(ls[:40]), rtol=1e-12)
    # Along a null direction l'Ql is rounding (~1e-16 |Q|) and its square root ~1e-8: both sides
    # agree only to that, sqrt(eps) conditioning of sqrt(l'Ql) at zero, not a defect.
    np.testing.assert_allclose(np.einsum("ki,ki->k", ls, pts), s.support(ls), rtol=1e-12, atol=1e-7)
    # x is in the closed convex set S iff d'x <= rho(d | S) for every d; rho(d) computed directly.
    ds = sphere(rng, 3000, n)
    rho_d = ds @ s.center + sum(w * np.sqrt(np.maximum(np.einsum("ki,ij,kj->k", ds, q, ds), 0.0))
                                for q, w in zip(s.shapes, s.weights))
    assert np.all(ds @ pts.T <= rho_d[:, None] + 1e-10)
    assert s.support_point(ls[0]).shape == (n,)


def test_sum_algebra():
    rng = np.random.default_rng(9)
    a, b = random_sum(rng, 3, (3, 1), (1.0, 2.0)), random_sum(rng, 3, (2,), (0.5,))
    ls = sphere(rng, 30, 3)
    np.testing.assert_allclose((a + b).support(ls), a.support(ls) + b.support(ls), rtol=1e-13)
    np.testing.assert_allclose((-a).support(ls), a.support(-ls), rtol=1e-13)
    rows = rng.normal(size=(2, 3))
    ls2 = sphere(rng, 30, 2)
    np.testing.assert_allclose(a.project(rows).support(ls2), a.support(ls2 @ rows), rtol=1e-12)
    outline = a.project(rows).outline_2d(64)
    th = np.linspace(0.0, 2 * np.pi, 64)
    dirs = np.stack([np.cos(th), np.sin(th)], axis=1)
    np.testing.assert_allclose(np.einsum("ki,ki->k", dirs, outline), a.project(rows).support(dirs), rtol=1e-12)


# (c) tight external ellipsoid ------------------------------------------------------------------

def sum_support_direct(s, ds):
    return ds @ s.center + sum(w * np.sqrt(np.maximum(np.einsum("ki,ij,kj->k", ds, q, ds), 0.0))
                               for q, w in zip(s.shapes, s.weights))


@pytest.mark.parametrize("seed", range(4))
def test_tight_external_ellipsoid_contains_sum_and_touches(seed):
    rng = np.random.default_rng(seed)
    n = 3
    s = random_sum(rng, n, (3, 2, 3), rng.uniform(0.2, 2.0, size=3))
    l = sphere(rng, 1, n)[0]
    e = tight_external_ellipsoid(s, l)
    np.testing.assert_array_equal(e.center, s.center)
    minv = np.linalg.inv(e.shape)
    # Sampled points of the Minkowski sum: interior combinations and boundary points x(d).
    pts = s.center + sum(w * ball(rng, 20_000, n) @ factor(q).T for q, w in zip(s.shapes, s.weights))
    ds = sphere(rng, 5000, n)
    boundary = s.center + sum(
        w * (ds @ q) / np.sqrt(np.einsum("ki,ij,kj->k", ds, q, ds))[:, None] for q, w in zip(s.shapes, s.weights))
    for x in (pts, boundary):
        d = x - s.center
        assert np.all(np.einsum("ki,ij,kj->k", d, minv, d) <= 1.0 + 1e-9)
    # Containment as support functions: rho(d | E) >= rho(d | S) for every d.
    rho_e = ds @ e.center + np.sqrt(np.einsum("ki,ij,kj->k", ds, e.shape, ds))
    assert np.all(rho_e >= sum_support_direct(s, ds) - 1e-10)
    # Touching along l.
    touch_e = l @ e.center + np.sqrt(l @ e.shape @ l)
    assert touch_e == pytest.approx(sum_support_direct(s, l[None])[0], rel=1e-9)


def test_tight_external_of_one_ellipsoid_is_itself():
    rng = np.random.default_rng(2)
    q = psd(rng, 3, 3)
    s = EllipsoidSum(np.ones(3), q[None], [1.7])
    e = tight_external_ellipsoid(s, sphere(rng, 1, 3)[0])
    np.testing.assert_allclose(e.shape, 1.7**2 * q, rtol=1e-12)


def test_tight_external_with_a_summand_flat_along_l():
    """A summand with l'Q l = 0 cannot be touched exactly by any ellipsoid (a flat face); the
    result must still contain the sum and touch up to the documented floor (~1e-6 relative)."""
    q1, q2 = np.diag([1.0, 2.0, 0.5]), np.diag([0.0, 1.0, 1.0])
    s = EllipsoidSum(np.zeros(3), np.stack([q1, q2]), [1.0, 1.0])
    l = np.array([1.0, 0.0, 0.0])
    e = tight_external_ellipsoid(s, l)
    rng = np.random.default_rng(4)
    ds = sphere(rng, 5000, 3)
    rho_e = np.sqrt(np.einsum("ki,ij,kj->k", ds, e.shape, ds))
    assert np.all(rho_e >= sum_support_direct(s, ds) - 1e-10)
    assert np.sqrt(l @ e.shape @ l) == pytest.approx(1.0, rel=1e-5)
    point = tight_external_ellipsoid(EllipsoidSum(np.ones(3), np.zeros((2, 3, 3)), [1.0, 1.0]), l)
    np.testing.assert_array_equal(point.shape, 0.0)


# (d) invalid inputs ----------------------------------------------------------------------------

@pytest.mark.parametrize("call, match", [
    (lambda: Ellipsoid([np.nan, 0.0], np.eye(2)), "center: expected finite"),
    (lambda: Ellipsoid([[0.0, 0.0]], np.eye(2)), "center: expected a 1-D vector"),
    (lambda: Ellipsoid([0.0, 0.0], np.diag([1.0, np.inf])), "shape: expected finite"),
    (lambda: Ellipsoid([0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]]), "shape: expected a symmetric matrix"),
    (lambda: Ellipsoid([0.0, 0.0], np.diag([1.0, -0.1])), "shape: expected a positive semidefinite"),
    (lambda: Ellipsoid([0.0, 0.0], np.eye(3)), r"shape: expected shape \(2, 2\)"),
    (lambda: Ellipsoid([0.0, 0.0], np.eye(2)).support([1.0, 0.0, 0.0]), r"directions: expected shape \(2,\)"),
    (lambda: Ellipsoid(np.zeros(3), np.eye(3)).boundary_2d(), "2-D"),
    (lambda: EllipsoidSum(np.zeros(2), np.eye(2)[None], [-1.0]), "weights >= 0"),
    (lambda: EllipsoidSum(np.zeros(2), np.stack([np.eye(2)] * 2), [1.0]), "2 shapes but 1 weights"),
    (lambda: EllipsoidSum(np.zeros(2), np.full((1, 2, 2), np.nan), [1.0]), "finite"),
    (lambda: EllipsoidSum([np.inf, 0.0], np.eye(2)[None], [1.0]), "finite"),
    (lambda: EllipsoidSum(np.zeros(3), np.eye(3)[None], [1.0]).outline_2d(), "2-D"),
    (lambda: tight_external_ellipsoid(Ellipsoid(np.zeros(2), np.eye(2)).as_sum(), [np.nan, 1.0]),
     "direction: expected finite"),
    (lambda: tight_external_ellipsoid(Ellipsoid(np.zeros(2), np.eye(2)).as_sum(), [1.0, 0.0, 0.0]),
     "direction: expected length 2"),
])
def test_invalid_input_is_rejected(call, match):
    with pytest.raises(InvalidInput, match=match):
        call()


# EllipsoidSum shapes must be symmetric PSD (P, n, n) (docs/math.md section 2), and no support
# function may turn a non-finite direction into a NaN margin.
SUM_AND_DIRECTION_CHECKS = [
    pytest.param(lambda: EllipsoidSum(np.zeros(2), -np.eye(2)[None], [1.0]), "positive semidefinite",
                 id="sum-non-psd-shape"),
    pytest.param(lambda: EllipsoidSum(np.zeros(2), np.array([[[1.0, 5.0], [0.0, 1.0]]]), [1.0]), "symmetric",
                 id="sum-asymmetric-shape"),
    pytest.param(lambda: EllipsoidSum(np.zeros(2), np.eye(4)[None], np.ones(4)), "shape",
                 id="sum-4x4-shape-reshaped-into-four-2x2"),
    pytest.param(lambda: EllipsoidSum(np.zeros(2), np.eye(3)[None], [1.0]), "shape", id="sum-3x3-shape-for-2d"),
    pytest.param(lambda: Ellipsoid([0.0, 0.0], np.eye(2)).support([np.nan, 1.0]), "finite",
                 id="support-nan-direction"),
    pytest.param(lambda: EllipsoidSum(np.zeros(2), np.eye(2)[None], [1.0]).support([np.inf, 1.0]), "finite",
                 id="sum-support-inf-direction"),
]


@pytest.mark.parametrize("call, match", SUM_AND_DIRECTION_CHECKS)
def test_sum_shapes_and_directions_are_validated(call, match):
    with pytest.raises(InvalidInput, match=match):
        call()


# (e) properties of the support function --------------------------------------------------------

@st.composite
def ellipsoids(draw):
    n = draw(st.integers(1, 4))
    rank = draw(st.integers(0, n))
    f = draw(arrays(np.float64, (n, rank), elements=st.floats(-3, 3)))
    c = draw(arrays(np.float64, n, elements=st.floats(-5, 5)))
    return Ellipsoid(c, f @ f.T)


def directions(n):
    return arrays(np.float64, n, elements=st.floats(-3, 3))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_support_is_positively_homogeneous_and_subadditive(data):
    e = data.draw(ellipsoids())
    n = e.dim
    l1, l2 = data.draw(directions(n)), data.draw(directions(n))
    t = data.draw(st.floats(0.0, 100.0))
    scale = 1.0 + np.abs(e.center).sum() + np.abs(e.shape).sum()
    tol = 1e-9 * scale * (1.0 + t) * (1.0 + np.abs(l1).sum() + np.abs(l2).sum())
    assert abs(e.support(t * l1) - t * e.support(l1)) <= tol
    assert e.support(l1 + l2) <= e.support(l1) + e.support(l2) + tol
    s = e.as_sum() + EllipsoidSum(-e.center, e.shape[None] * 0.5, [2.0])
    assert abs(s.support(t * l1) - t * s.support(l1)) <= 3 * tol
    assert s.support(l1 + l2) <= s.support(l1) + s.support(l2) + 3 * tol
