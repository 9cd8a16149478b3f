"""Separating directions: the outer maximisation over l of MATH.md section 7, done per time.

For position sets E (ego) and I (intruder) at one time, the margin along a unit direction ell is

    f(ell) = -rho(-ell | I) - rho(ell | E) = -rho(ell | D),   D = E + (-I),

the gap between the ego's farthest point along ell and the intruder's nearest. Its maximum over
the unit sphere is the Euclidean distance between the sets when they are disjoint (negative: they
overlap). f is concave and positively homogeneous, so on the part of the sphere where it is
positive every local maximum is the global one; where the sets overlap several starts are used.

Everything here is batched: B independent problems (times x intruders) in one numpy pass.
"""

from __future__ import annotations

import numpy as np

from .ellipsoid import EllipsoidSum

__all__ = ["stack_sums", "difference", "maximise_margin", "unit_rows", "axis_starts"]


def stack_sums(sums: list[EllipsoidSum]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pad a list of sums to arrays: centers (B, d), shapes (B, P, d, d), weights (B, P)."""
    d = sums[0].dim
    p = max(s.shapes.shape[0] for s in sums)
    centers = np.stack([s.center for s in sums])
    shapes = np.zeros((len(sums), p, d, d))
    weights = np.zeros((len(sums), p))
    for b, s in enumerate(sums):
        shapes[b, : s.shapes.shape[0]] = s.shapes
        weights[b, : s.weights.shape[0]] = s.weights
    return centers, shapes, weights


def difference(ego: tuple, intruder: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """D = E + (-I) for stacked sums (centers, shapes, weights), batched over the first axis."""
    return (ego[0] - intruder[0], np.concatenate([ego[1], intruder[1]], axis=1),
            np.concatenate([ego[2], intruder[2]], axis=1))


def unit_rows(v: np.ndarray, fallback=None) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows become `fallback` (default e_1)."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.zeros(v.shape[-1]) if fallback is None else np.asarray(fallback, dtype=float)
    if fallback is None:
        fb[0] = 1.0
    return np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), fb)


def axis_starts(batch: int, dim: int) -> np.ndarray:
    """The 2 dim signed coordinate axes as starts, shape (2 dim, batch, dim)."""
    eye = np.eye(dim)
    return np.concatenate([eye, -eye])[:, None, :].repeat(batch, axis=1)


def _value_grad(c, q, w, ell):
    """f = -rho(ell | D), its gradient and Hessian in R^d, batched over rows."""
    ql = np.einsum("bpij,bj->bpi", q, ell)                           # (B, P, d)
    s = np.sqrt(np.maximum(np.matmul(ql, ell[:, :, None])[..., 0], 0.0))
    rho = np.einsum("bi,bi->b", c, ell) + np.einsum("bp,bp->b", w, s)
    pos = s > 1e-300
    inv = np.where(pos, w / np.where(pos, s, 1.0), 0.0)
    grad = c + np.einsum("bpi,bp->bi", ql, inv)
    inv3 = np.where(pos, inv / np.where(pos, s, 1.0) ** 2, 0.0)
    d = ell.shape[1]
    hess = np.matmul(inv[:, None, :], q.reshape(len(q), q.shape[1], d * d))[:, 0].reshape(-1, d, d)
    hess = hess - np.matmul((ql * inv3[..., None]).transpose(0, 2, 1), ql)
    return -rho, -grad, -hess


def maximise_margin(centers: np.ndarray, shapes: np.ndarray, weights: np.ndarray,
                    starts: np.ndarray, iterations: int = 40, tol: float = 1e-10):
    """max over unit ell of f(ell) = -rho(ell | D_b), for each of B sets D_b.

    centers (B, d), shapes (B, P, d, d), weights (B, P): D_b = c_b + sum_p w_bp E(0, Q_bp).
    starts (S, B, d): starting directions (normalised here). Riemannian Newton on the sphere,
    safeguarded: a Newton step is kept only if it raises f, otherwise a gradient step whose length
    adapts; so the result is never worse than the best start. Where the sets are apart (f > 0) the
    Riemannian Hessian is negative definite and Newton converges quadratically from any start in
    that region. Returns (ell (B, d) unit, margin (B,)).
    """
    s_count, b_count, dim = starts.shape
    c = np.tile(centers, (s_count, 1))
    q = np.tile(shapes, (s_count, 1, 1, 1))
    w = np.tile(weights, (s_count, 1))
    ell = unit_rows(starts.reshape(-1, dim))
    f, g, h = _value_grad(c, q, w, ell)
    scale = np.linalg.norm(c, axis=1) + np.sum(w * np.sqrt(np.maximum(np.trace(q, axis1=2, axis2=3), 0)), axis=1)
    scale = np.maximum(scale, 1e-12)
    step = 0.5 / scale
    eye = np.eye(dim)
    idx = np.arange(len(ell))                                        # rows still moving
    for _ in range(iterations):
        if idx.size == 0:
            break
        e, gi, hi = ell[idx], g[idx], h[idx]
        proj = eye - e[:, :, None] * e[:, None, :]
        rg = np.matmul(proj, gi[..., None])[..., 0]
        moving = np.linalg.norm(rg, axis=1) > tol * scale[idx]
        idx, e, gi, hi, proj, rg = idx[moving], e[moving], gi[moving], hi[moving], proj[moving], rg[moving]
        if idx.size == 0:
            break
        fi = f[idx]
        hr = proj @ hi @ proj - np.sum(e * gi, axis=1)[:, None, None] * proj - e[:, :, None] * e[:, None, :]
        # Modified Newton: curvature magnitudes |lambda| (floored), so v is always an ascent
        # direction, and the exact Newton step wherever the Hessian is negative definite.
        lam, vec = np.linalg.eigh(hr)
        floor = 1e-9 * scale[idx, None]
        coef = np.einsum("bij,bi->bj", vec, rg) / np.maximum(np.abs(lam), floor)
        v = np.einsum("bij,bj->bi", vec, coef)
        v = np.where(np.all(np.isfinite(v), axis=1)[:, None], v, step[idx, None] * rg)
        predicted = np.sum(v * rg, axis=1)                          # first-order gain of the step
        trial = unit_rows(e + v)
        ft, gt, ht = _value_grad(c[idx], q[idx], w[idx], trial)
        ok = ft > fi
        if not np.all(ok):
            miss = np.flatnonzero(~ok)
            alt = unit_rows(e[miss] + step[idx[miss], None] * rg[miss])
            fa, ga, ha = _value_grad(c[idx[miss]], q[idx[miss]], w[idx[miss]], alt)
            better = fa > fi[miss]
            take = miss[better]
            trial[take], ft[take], gt[take], ht[take] = alt[better], fa[better], ga[better], ha[better]
            ok[take] = True
            step[idx[miss]] *= np.where(better, 1.6, 0.35)
        upd = idx[ok]
        gain = ft[ok] - f[upd]
        ell[upd], f[upd], g[upd], h[upd] = trial[ok], ft[ok], gt[ok], ht[ok]
        # A row is done when no step improves it (converged to rounding) or the gain is negligible.
        done = np.zeros(len(idx), dtype=bool)
        tiny = 1e-12 * (np.abs(fi) + scale[idx])
        done[~ok] = (predicted[~ok] <= tiny[~ok]) | (step[idx[~ok]] * np.linalg.norm(rg[~ok], axis=1) < 1e-9)
        done[ok] = gain <= 1e-3 * tiny[ok]
        idx = idx[~done]
    f = f.reshape(s_count, b_count)
    best = np.argmax(f, axis=0)
    ell = ell.reshape(s_count, b_count, dim)[best, np.arange(b_count)]
    return ell, f[best, np.arange(b_count)]
