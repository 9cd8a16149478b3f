"""Separating directions: the outer maximisation over l of docs/math.md section 7, done per time.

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

__all__ = ["concat_batches", "difference", "maximise_margin", "unit_rows", "axis_starts"]


def concat_batches(batches: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stacked sums (centers (B_i, d), shapes (B_i, P_i, d, d), weights (B_i, P_i)) joined along the
    batch axis, the shorter sums padded with zero-weight terms: one search for all of them."""
    p = max(b[1].shape[1] for b in batches)
    d = batches[0][0].shape[1]

    def pad(q, w):
        extra = p - q.shape[1]
        if extra == 0:
            return q, w
        return (np.concatenate([q, np.zeros((q.shape[0], extra, d, d))], axis=1),
                np.concatenate([w, np.zeros((w.shape[0], extra))], axis=1))

    padded = [pad(q, w) for _, q, w in batches]
    return (np.concatenate([b[0] for b in batches]), np.concatenate([q for q, _ in padded]),
            np.concatenate([w for _, w in padded]))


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


def _spread_terms(qt, ell):
    """(Q_p ell (B, d, P), sqrt(ell' Q_p ell) (B, P)) for qt (B, d, d, P), Q_p symmetric."""
    b, d, _, p = qt.shape
    ql = (ell[:, None, :] @ qt.reshape(b, d, d * p)).reshape(b, d, p)
    return ql, np.sqrt(np.maximum((ell[:, None, :] @ ql)[:, 0], 0.0))


def _value(c, qt, w, ell):
    """f = -rho(ell | D) alone, batched over rows (qt as in _value_grad)."""
    _, s = _spread_terms(qt, ell)
    return -(np.einsum("bi,bi->b", c, ell) + np.einsum("bp,bp->b", w, s))


def _value_grad(c, qt, w, ell):
    """f = -rho(ell | D), its gradient and Hessian in R^d, batched over rows.

    qt (B, d, d, P): the shapes with the term axis last, so every product below is one long
    vector operation per row rather than P tiny 3x3 ones (measured: 2.3x faster for P = 338)."""
    b, d, _, p = qt.shape
    ql, s = _spread_terms(qt, ell)
    rho = np.einsum("bi,bi->b", c, ell) + np.einsum("bp,bp->b", w, s)
    pos = s > 1e-300
    inv = np.divide(w, s, out=np.zeros_like(s), where=pos)
    grad = c + (ql @ inv[:, :, None])[..., 0]
    inv3 = np.divide(inv, s * s, out=np.zeros_like(s), where=pos)
    hess = (qt.reshape(b, d * d, p) @ inv[:, :, None]).reshape(b, d, d)
    hess = hess - (ql * inv3[:, None, :]) @ ql.transpose(0, 2, 1)
    return -rho, -grad, -hess


def maximise_margin(centers: np.ndarray, shapes: np.ndarray, weights: np.ndarray,
                    starts: np.ndarray, iterations: int = 40, tol: float = 1e-10):
    """max over unit ell of f(ell) = -rho(ell | D_b), for each of B sets D_b.

    centers (B, d), shapes (B, P, d, d), weights (B, P): D_b = c_b + sum_p w_bp E(0, Q_bp).
    starts (S, B, d): starting directions (normalised here). Riemannian Newton on the sphere,
    safeguarded: a Newton step is kept only if it raises f, otherwise a gradient step whose length
    adapts; so the result is never worse than the best start. Where the sets are apart (f > 0) the
    Riemannian Hessian is negative definite and Newton converges quadratically from any start in
    that region, to the one maximum there: so where the best start is already positive only that
    start is searched on, and the others only where no start is. Returns (ell (B, d) unit,
    margin (B,)).
    """
    s_count, b_count, dim = starts.shape
    c, w = np.asarray(centers, dtype=float), np.asarray(weights, dtype=float)
    qt = np.ascontiguousarray(np.moveaxis(np.asarray(shapes, dtype=float), 1, -1))   # (B, d, d, P)
    scale = np.linalg.norm(c, axis=1) + np.sum(w * np.sqrt(np.maximum(np.einsum("biip->bp", qt), 0)), axis=1)
    scale = np.maximum(scale, 1e-12)
    first = unit_rows(starts.reshape(-1, dim)).reshape(s_count, b_count, dim)
    # Rows of the search: (start, problem) pairs, all starts where no start is apart yet.
    if s_count > 1:
        f0 = np.stack([_value(c, qt, w, first[k]) for k in range(s_count)])
        lead = np.argmax(f0, axis=0)
        apart = f0[lead, np.arange(b_count)] > 0
        keep = (np.arange(s_count)[:, None] == lead[None, :]) | ~apart[None, :]
        which, prob = np.nonzero(keep)
    else:
        which, prob = np.zeros(b_count, dtype=int), np.arange(b_count)
    ell = first[which, prob]
    single = s_count == 1
    if not single:
        c, qt, w, scale = c[prob], qt[prob], w[prob], scale[prob]
    f, g, h = _value_grad(c, qt, w, ell)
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
        ft, gt, ht = _value_grad(c[idx], qt[idx], w[idx], trial)
        ok = ft > fi
        if not np.all(ok):
            miss = np.flatnonzero(~ok)
            alt = unit_rows(e[miss] + step[idx[miss], None] * rg[miss])
            fa, ga, ha = _value_grad(c[idx[miss]], qt[idx[miss]], w[idx[miss]], alt)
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
    if single:
        return ell, f
    # Per problem, the best of its rows (a start left out was below the lead, which only rose).
    best_f = np.full(b_count, -np.inf)
    np.maximum.at(best_f, prob, f)
    pick = np.flatnonzero(f == best_f[prob])
    out = np.full((b_count, dim), np.nan)                           # NaN only where every f was
    out[prob[pick]] = ell[pick]
    return out, best_f
