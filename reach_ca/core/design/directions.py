"""Separating directions: the outer maximisation over l of docs/math.md section 7, done per time.

For position sets E (ego) and I (intruder) at one time, the margin along a unit direction ell is

    f(ell) = -rho(-ell | I) - rho(ell | E) = -rho(ell | D),   D = E + (-I),

the gap between the ego's farthest point along ell and the intruder's nearest. Its maximum over
the unit sphere is the Euclidean distance between the sets when they are disjoint (negative: they
overlap). f is concave and positively homogeneous, so on the part of the sphere where it is
positive every local maximum is the global one; where the sets overlap several starts are used.

Everything here is batched: B independent problems (times x intruders) in one numpy pass, the
shapes shared by many rows (`SetBatch`) stored and multiplied once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SetBatch", "maximise_margin", "maximise_margin_batch", "unit_rows", "axis_starts"]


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


@dataclass(frozen=True, eq=False)
class SetBatch:
    """B sums D_b = c_b + sum_p w_bp E(0, Q_bp) whose terms come in two parts.

    centers (B, d). Own terms, one set per row: own (B, Po, d, d) symmetric, own_w (B, Po).
    Shared terms: shared (G, Ps, d, d), the same shapes for every row of a group (a reachable
    tube's input terms are one set of shapes for all times of a phase, only their weights vary),
    group (B,) in 0..G-1, shared_w (B, Ps). With the shapes stored once per group, a search over
    B rows moves B (Po + Ps) numbers per term product instead of B (Po + Ps) d^2.
    """

    centers: np.ndarray
    own: np.ndarray
    own_w: np.ndarray
    shared: np.ndarray
    group: np.ndarray
    shared_w: np.ndarray

    @classmethod
    def dense(cls, centers, shapes, weights) -> "SetBatch":
        """Every term its row's own: shapes (B, P, d, d), weights (B, P)."""
        c = np.asarray(centers, dtype=float)
        d = c.shape[1]
        return cls(c, np.asarray(shapes, dtype=float), np.asarray(weights, dtype=float), np.zeros((1, 0, d, d)),
                   np.zeros(len(c), dtype=int), np.zeros((len(c), 0)))

    @classmethod
    def ego_minus_intruders(cls, ego_parts: tuple, intruders: list[tuple]) -> "SetBatch":
        """D = E + (-I_j) for every intruder j and time t, rows (j, t).

        ego_parts: (centers (T, d), init (T, d, d), classes (C, d, d), weights (T, 1 + C)), as
        ReachTube.sum_parts gives: the ego's classes become the batch's one shared group.
        intruders: per intruder its stacked sets (centers (T, d), shapes (T, P_j, d, d), weights
        (T, P_j)); each row's own terms are the ego's initial image and the intruder's terms.
        An intruder given in parts instead, as ReachTube.sum_parts gives them (centers (T, d),
        init (T, d, d), classes (C_j, d, d), weights (T, 1 + C_j)), keeps its classes shared too:
        its rows are one group whose shapes are the ego's classes and its own, so a peer's tube
        with many classes costs a product per group, not its shapes copied into every row."""
        if intruders and all(len(parts) == 4 for parts in intruders):
            return cls._ego_minus_parts(ego_parts, intruders)
        c, init, classes, w = ego_parts
        own = [(np.concatenate([init[:, None], q], axis=1), np.concatenate([w[:, :1], wj], axis=1))
               for _, q, wj in intruders]
        po = max(q.shape[1] for q, _ in own)
        own = [_pad_terms(q, wq, po) for q, wq in own]
        count = len(intruders)
        return cls(np.concatenate([c - ci for ci, _, _ in intruders]), np.concatenate([q for q, _ in own]),
                   np.concatenate([wq for _, wq in own]), classes[None], np.zeros(count * len(c), dtype=int),
                   np.tile(w[:, 1:], (count, 1)))

    @classmethod
    def _ego_minus_parts(cls, ego_parts: tuple, intruders: list[tuple]) -> "SetBatch":
        """ego_minus_intruders with every intruder in parts: rows (j, t), own terms the two
        initial images, group j the ego's classes followed by intruder j's (zero-padded)."""
        c, init, classes, w = ego_parts
        t_count, count = len(c), len(intruders)
        ps = classes.shape[0] + max(ci.shape[0] for _, _, ci, _ in intruders)
        d = c.shape[1]
        shared = np.zeros((count, ps, d, d))
        shared_w = np.zeros((count, t_count, ps))
        shared[:, :classes.shape[0]] = classes
        shared_w[:, :, :classes.shape[0]] = w[:, 1:]
        own = np.empty((count, t_count, 2, d, d))
        own_w = np.empty((count, t_count, 2))
        own[:, :, 0], own_w[:, :, 0] = init, w[:, 0]
        for j, (_, ij, cj, wj) in enumerate(intruders):
            at = classes.shape[0]
            shared[j, at:at + cj.shape[0]] = cj
            shared_w[j, :, at:at + cj.shape[0]] = wj[:, 1:]
            own[j, :, 1], own_w[j, :, 1] = ij, wj[:, 0]
        centers = np.concatenate([c - cj for cj, _, _, _ in intruders])
        return cls(centers, own.reshape(-1, 2, d, d), own_w.reshape(-1, 2), shared,
                   np.repeat(np.arange(count), t_count), shared_w.reshape(-1, ps))

    @property
    def size(self) -> int:
        return len(self.centers)

    def rows(self, idx) -> "SetBatch":
        """The sets of rows `idx` (the shared shapes are kept whole)."""
        return SetBatch(self.centers[idx], self.own[idx], self.own_w[idx], self.shared, self.group[idx],
                        self.shared_w[idx])

    @staticmethod
    def join(batches: list["SetBatch"]) -> "SetBatch":
        """Rows of all batches in order, own and shared terms padded with zero-weight terms."""
        po = max(b.own.shape[1] for b in batches)
        ps = max(b.shared.shape[1] for b in batches)
        own = [_pad_terms(b.own, b.own_w, po) for b in batches]
        shared = [_pad_terms(b.shared, b.shared_w, ps) for b in batches]
        first = np.cumsum([0] + [len(b.shared) for b in batches[:-1]])
        return SetBatch(np.concatenate([b.centers for b in batches]), np.concatenate([q for q, _ in own]),
                        np.concatenate([w for _, w in own]), np.concatenate([q for q, _ in shared]),
                        np.concatenate([b.group + g0 for b, g0 in zip(batches, first)]),
                        np.concatenate([w for _, w in shared]))


def _pad_terms(shapes, weights, count):
    """shapes (..., P, d, d) and weights (B, P) padded to `count` terms with zero-weight ones."""
    extra = count - shapes.shape[-3]
    if extra == 0:
        return shapes, weights
    d = shapes.shape[-1]
    return (np.concatenate([shapes, np.zeros(shapes.shape[:-3] + (extra, d, d))], axis=-3),
            np.concatenate([weights, np.zeros((weights.shape[0], extra))], axis=1))


class _Prepared:
    """A SetBatch laid out for the search: own shapes with the term axis last, shared shapes as
    the matrices of one product per group, and `take` for a subset of rows (shared shapes are
    not copied)."""

    def __init__(self, batch: SetBatch, rows=None, parent=None):
        if parent is None:
            self.c, self.wo, self.ws, self.group = batch.centers, batch.own_w, batch.shared_w, batch.group
            self.qo = np.ascontiguousarray(np.moveaxis(batch.own, 1, -1))          # (B, d, d, Po)
            g, ps, d, _ = batch.shared.shape
            # (d, d Ps) with [j, i Ps + p] = Q_p[j, i]: ell @ it = Q_p ell for every p at once
            self.lq = np.ascontiguousarray(batch.shared.transpose(0, 2, 3, 1)).reshape(g, d, d * ps)
            self.q9 = batch.shared.reshape(g, ps, d * d)                          # (G, Ps, d d)
            self.where = [(k, np.flatnonzero(self.group == k)) for k in range(g)] if ps else []
        else:
            self.c, self.wo, self.ws, self.group = (parent.c[rows], parent.wo[rows], parent.ws[rows],
                                                    parent.group[rows])
            self.qo, self.lq, self.q9 = parent.qo[rows], parent.lq, parent.q9
            self.where = [(k, np.flatnonzero(self.group == k)) for k, _ in parent.where]
            self.where = [(k, at) for k, at in self.where if at.size]
        self.w = np.concatenate([self.wo, self.ws], axis=1)

    def take(self, rows) -> "_Prepared":
        return _Prepared(None, rows, self)

    def spread(self, ell):
        """(Q_p ell (B, d, P), sqrt(ell' Q_p ell) (B, P)) over own then shared terms."""
        b, d, _, po = self.qo.shape
        ql_own = (ell[:, None, :] @ self.qo.reshape(b, d, d * po)).reshape(b, d, po)
        ps = self.ws.shape[1]
        ql = np.zeros((b, d, po + ps))
        ql[:, :, :po] = ql_own
        for k, at in self.where:
            ql[at, :, po:] = (ell[at] @ self.lq[k]).reshape(-1, d, ps)
        return ql, np.sqrt(np.maximum(np.einsum("bdp,bd->bp", ql, ell), 0.0))

    def weighted_shapes(self, inv):
        """sum_p inv_bp Q_bp (B, d, d) for weights inv (B, Po + Ps)."""
        b, d, _, po = self.qo.shape
        out = (self.qo.reshape(b, d * d, po) @ inv[:, :po, None])[..., 0]
        for k, at in self.where:
            out[at] += inv[at, po:] @ self.q9[k]
        return out.reshape(b, d, d)


def _value(batch: _Prepared, ell):
    """f = -rho(ell | D) alone, batched over rows."""
    _, s = batch.spread(ell)
    return -(np.einsum("bi,bi->b", batch.c, ell) + np.einsum("bp,bp->b", batch.w, s))


def _value_grad(batch: _Prepared, ell):
    """f = -rho(ell | D), its gradient and Hessian in R^d, batched over rows: every product is one
    long vector operation per row (own terms) or one matrix product per group (shared terms),
    never P tiny d x d ones."""
    ql, s = batch.spread(ell)
    c, w = batch.c, batch.w
    rho = np.einsum("bi,bi->b", c, ell) + np.einsum("bp,bp->b", w, s)
    pos = s > 1e-300
    inv = np.divide(w, s, out=np.zeros_like(s), where=pos)
    grad = c + (ql @ inv[:, :, None])[..., 0]
    inv3 = np.divide(inv, s * s, out=np.zeros_like(s), where=pos)
    hess = batch.weighted_shapes(inv)
    hess = hess - (ql * inv3[:, None, :]) @ ql.transpose(0, 2, 1)
    return -rho, -grad, -hess


# Relative first-order gain (of a row's scale, m) below which a search row counts as converged:
# the margin it leaves is below 1e-11 of the sets' size (1e-10 m for sets of 10 m).
CONVERGED = 1e-11


def maximise_margin(centers: np.ndarray, shapes: np.ndarray, weights: np.ndarray,
                    starts: np.ndarray, iterations: int = 40, tol: float = 1e-10):
    """max over unit ell of f(ell) = -rho(ell | D_b), for each of B sets D_b.

    centers (B, d), shapes (B, P, d, d), weights (B, P): D_b = c_b + sum_p w_bp E(0, Q_bp).
    starts (S, B, d). See `maximise_margin_batch`, which this calls with every term a row's own.
    Returns (ell (B, d) unit, margin (B,)).
    """
    return maximise_margin_batch(SetBatch.dense(centers, shapes, weights), starts, iterations, tol)


def maximise_margin_batch(batch: SetBatch, starts: np.ndarray, iterations: int = 40, tol: float = 1e-10,
                          stop_above: float = np.inf):
    """max over unit ell of f(ell) = -rho(ell | D_b), for each of the B sets of `batch`.

    starts (S, B, d): starting directions (normalised here). Riemannian Newton on the sphere,
    safeguarded: a Newton step is kept only if it raises f, otherwise a gradient step whose length
    adapts; so the result is never worse than the best start. Where the sets are apart (f > 0) the
    Riemannian Hessian is negative definite and Newton converges quadratically from any start in
    that region, to the one maximum there: so where the best start is already positive only that
    start is searched on, and the others only where no start is. Returns (ell (B, d) unit,
    margin (B,)).

    stop_above: a row whose f reaches it stops there: its direction proves the sets at least
    that far apart, which is all a caller that only needs "apart by more than this" asks, and the
    reported f is then a lower bound of the maximum (the search only rises). A scalar, or one
    value per problem (B,). A start of NaNs is no start (the first start of every problem must
    be one): batches of problems with different numbers of starts are searched together.
    """
    s_count, b_count, dim = starts.shape
    prep = _Prepared(batch)
    traces = np.concatenate([np.einsum("bpii->bp", batch.own), np.einsum("gpii->gp", batch.shared)[batch.group]],
                            axis=1)
    scale = np.linalg.norm(prep.c, axis=1) + np.sum(prep.w * np.sqrt(np.maximum(traces, 0)), axis=1)
    scale = np.maximum(scale, 1e-12)
    stop = np.broadcast_to(np.asarray(stop_above, dtype=float), (b_count,))
    valid = np.all(np.isfinite(starts), axis=2)                      # (S, B)
    first = unit_rows(np.where(valid[..., None], starts, 1.0).reshape(-1, dim)).reshape(s_count, b_count, dim)
    # Rows of the search: (start, problem) pairs, all starts where no start is apart yet.
    if s_count > 1:
        f0 = np.where(valid, np.stack([_value(prep, first[k]) for k in range(s_count)]), -np.inf)
        lead = np.argmax(f0, axis=0)
        apart = f0[lead, np.arange(b_count)] > 0
        keep = (np.arange(s_count)[:, None] == lead[None, :]) | (~apart[None, :] & valid)
        which, prob = np.nonzero(keep)
    else:
        which, prob = np.zeros(b_count, dtype=int), np.arange(b_count)
    ell = first[which, prob]
    single = s_count == 1
    if not single:
        prep, scale, stop = prep.take(prob), scale[prob], stop[prob]
    f, g, h = _value_grad(prep, ell)
    step = 0.5 / scale
    eye = np.eye(dim)
    idx = np.flatnonzero(f < stop)                                    # rows still moving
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
        # A row whose step would gain less than CONVERGED of its scale is at its maximum: from
        # there Newton's next gain is below rounding (quadratic convergence), so it is not tried.
        settled = predicted <= CONVERGED * scale[idx]
        if np.any(settled):
            keep = ~settled
            idx, e, gi, hi, rg, fi, v, predicted = (idx[keep], e[keep], gi[keep], hi[keep], rg[keep], fi[keep],
                                                    v[keep], predicted[keep])
            if idx.size == 0:
                break
        trial = unit_rows(e + v)
        ft, gt, ht = _value_grad(prep.take(idx), trial)
        ok = ft > fi
        if not np.all(ok):
            miss = np.flatnonzero(~ok)
            alt = unit_rows(e[miss] + step[idx[miss], None] * rg[miss])
            fa, ga, ha = _value_grad(prep.take(idx[miss]), alt)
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
        done[ok] = (gain <= 1e-3 * tiny[ok]) | (ft[ok] >= stop[upd])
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
