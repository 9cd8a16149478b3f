"""The assembled form of the control-set program (core.design.program, docs/math.md section 6):
where each variable lives in Clarabel's x (`Layout`), the rows of one constraint family
(`RowBlock`, one builder per family: lift, separation, static, shortfall, size bound,
containment, smoothness) and their placement in Clarabel's cone order (`assemble`).

A new constraint family (a geofence, another vehicle's committed tube) is one new builder
Layout -> RowBlock (or a list of them); its parametric entries are named, and `assemble` says
where their numbers go in A.data and b, so an update writes them in place (a fixed pattern).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import clarabel
import numpy as np
import scipy.sparse as sp

from reach_ca.core.base.errors import InvalidInput

__all__ = ["Layout", "RowBlock", "Assembled", "CONES", "assemble", "lift_rows", "separation_rows", "static_rows",
           "shortfall_rows", "size_bound_rows", "containment_rows", "smoothness_rows", "progress_rows",
           "deviation_bound_rows"]


@dataclass(frozen=True, eq=False)
class Layout:
    """Where each variable lives in Clarabel's x: integer index arrays into x.

    z (N, m) the normalised centres (row-major), a (N,), slack (F, N, J) one per separation row,
    t the worst shortfall, y (F, N, p) the position offsets of each phase, r the epigraph of the
    smoothness norm, d the epigraph of the progress objective's deviation norm and lag (F, N) its
    lag behind the goal-directed path at each row (both only in a program with `progress_rows`,
    Layout.of(..., progress=True); otherwise d = -1 and lag empty); `size` is the length of x.
    `tri` = (rows, steps) of the lower triangle
    (i <= r): the spread coefficients a separation row carries.
    """

    steps: int
    m: int
    phases: int
    intruders: int
    p: int
    z: np.ndarray
    a: np.ndarray
    slack: np.ndarray
    t: int
    y: np.ndarray
    r: int
    size: int
    tri: tuple
    d: int = -1
    lag: np.ndarray | None = None

    @classmethod
    def of(cls, steps: int, m: int, phases: int, intruders: int, p: int, progress: bool = False) -> "Layout":
        at = 0

        def take(*shape):
            nonlocal at
            count = int(np.prod(shape))
            out = at + np.arange(count).reshape(shape)
            at += count
            return out

        z, a, slack = take(steps, m), take(steps), take(phases, steps, intruders)
        t = int(take(1)[0])
        y = take(phases, steps, p)
        r = int(take(1)[0])
        # The progress objective's columns exist only in its program: the paper's is unchanged.
        d = int(take(1)[0]) if progress else -1
        lag = take(phases, steps) if progress else np.zeros((phases, 0), dtype=int)
        return cls(steps, m, phases, intruders, p, z, a, slack, t, y, r, at, np.tril_indices(steps), d, lag)


CONES = ("zero", "nonneg", "soc")


@dataclass(frozen=True, eq=False)
class RowBlock:
    """Rows of one constraint family in Clarabel's form A x + s = b, s in K, numbered from 0
    within the block.

    cone: one of CONES; sizes: the cone sizes in row order ((rows,) for 'zero' and 'nonneg', one
    entry per cone for 'soc'). rows, cols, vals (E,): the fixed entries of A (cols index x, see
    Layout); rhs (rows,): the fixed part of b. entries: name -> (rows (K,), cols (K,)), the A
    entries written on every solve, in the order their K values are given to `write`; slots:
    name -> rows (K,) of b written on every solve. Names are unique over the whole program.
    """

    cone: str
    sizes: tuple
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    rhs: np.ndarray
    entries: dict = field(default_factory=dict)
    slots: dict = field(default_factory=dict)

    @property
    def count(self) -> int:
        return int(sum(self.sizes))


class _Entries:
    """Collects fixed entries (row, col, value), broadcasting a scalar row or value over cols."""

    def __init__(self):
        self.rows, self.cols, self.vals = [], [], []

    def put(self, r, c, v) -> "_Entries":
        self.rows.append(np.broadcast_to(r, np.shape(c)).ravel())
        self.cols.append(np.asarray(c).ravel())
        self.vals.append(np.broadcast_to(v, np.shape(c)).astype(float).ravel())
        return self

    def block(self, cone: str, sizes, rhs=None, entries=None, slots=None) -> RowBlock:
        count = int(sum(sizes))

        def join(parts, kind):
            return np.concatenate(parts).astype(kind) if parts else np.zeros(0, kind)

        return RowBlock(cone, tuple(int(s) for s in sizes), join(self.rows, int), join(self.cols, int),
                        join(self.vals, float), np.zeros(count) if rhs is None else np.asarray(rhs, dtype=float),
                        entries or {}, slots or {})


# -- the constraint families: each a function of the Layout (and its own data) -> RowBlock(s) ----

def lift_rows(lay: Layout, lifts) -> RowBlock:
    """y_f - Lift_f z = 0 for every phase f (zero cone, F N p rows)."""
    e, size = _Entries(), lay.steps * lay.p
    for f, lift in enumerate(lifts):
        r_idx, c_idx = np.nonzero(lift)
        e.put(f * size + r_idx, lay.z.ravel()[c_idx], -lift[r_idx, c_idx])
        e.put(f * size + np.arange(size), lay.y[f].ravel(), 1.0)
    return e.block("zero", (lay.phases * size,))


def separation_rows(lay: Layout) -> RowBlock:
    """ell_frj' y_fr + sum_{i<=r} c_frji a_i - s_frj <= b_frj, row f N J + r J + j (nonnegative
    cone). Parametric: 'ell' (values in (f, j, r, p) order), 'spread' ((f, j, tri) order, tri as
    Layout.tri) and the right-hand sides 'b' ((f, r, j) order)."""
    tri_r, tri_i = lay.tri
    sep = np.arange(lay.slack.size).reshape(lay.slack.shape).transpose(0, 2, 1)    # (F, J, N) row numbers
    ell_rows = np.repeat(sep, lay.p, axis=-1)
    ell_cols = np.broadcast_to(lay.y.reshape(lay.phases, 1, -1), ell_rows.shape)
    c_rows = sep[:, :, tri_r]
    c_cols = np.broadcast_to(lay.a[tri_i], c_rows.shape)
    e = _Entries().put(np.arange(lay.slack.size), lay.slack.ravel(), -1.0)
    return e.block("nonneg", (lay.slack.size,),
                   entries={"ell": (ell_rows.ravel(), ell_cols.ravel()), "spread": (c_rows.ravel(), c_cols.ravel())},
                   slots={"b": np.arange(lay.slack.size)})


def static_rows(count: int):
    """The family of `count` static rows per constraint time (core.static: geofence faces,
    altitude limits, obstacles), a function Layout -> RowBlock for `extra_rows`:

        ell_frk' y_fr + sum_{i<=r} c_frki a_i - t <= b_frk      (nonnegative cone)

    row f N K + k N + r. They share the worst shortfall t with the separation rows, so a static
    constraint that cannot be met shows as shortfall like an intruder's. Parametric: 'static_ell'
    (values in (f, k, r, p) order), 'static_spread' ((f, k, tri) order, tri as Layout.tri) and
    the right-hand sides 'static_b' ((f, k, r) order)."""

    def build(lay: Layout) -> RowBlock:
        tri_r, tri_i = lay.tri
        n = lay.phases * count * lay.steps
        rows = np.arange(n).reshape(lay.phases, count, lay.steps)          # (F, K, N)
        ell_rows = np.repeat(rows, lay.p, axis=-1)
        ell_cols = np.broadcast_to(lay.y.reshape(lay.phases, 1, -1), ell_rows.shape)
        c_rows = rows[:, :, tri_r]
        c_cols = np.broadcast_to(lay.a[tri_i], c_rows.shape)
        e = _Entries().put(np.arange(n), np.full(n, lay.t), -1.0)
        return e.block("nonneg", (n,),
                       entries={"static_ell": (ell_rows.ravel(), ell_cols.ravel()),
                                "static_spread": (c_rows.ravel(), c_cols.ravel())},
                       slots={"static_b": np.arange(n)})

    return build


def shortfall_rows(lay: Layout) -> RowBlock:
    """s - t <= 0, -s <= 0, -t <= 0 (nonnegative cone): every slack at most the worst one."""
    n, s = lay.slack.size, lay.slack.ravel()
    e = _Entries().put(np.arange(n), s, 1.0).put(np.arange(n), np.full(n, lay.t), -1.0)
    e.put(n + np.arange(n), s, -1.0).put(2 * n, [lay.t], -1.0)
    return e.block("nonneg", (2 * n + 1,))


def size_bound_rows(lay: Layout) -> RowBlock:
    """-a <= -floor, a <= 1 (nonnegative cone); 'size_floor' (N,) the right-hand sides -floor
    (0: a >= 0), written by the lexicographic objective (core.design.objective)."""
    n = lay.steps
    e = _Entries().put(np.arange(n), lay.a, -1.0).put(n + np.arange(n), lay.a, 1.0)
    return e.block("nonneg", (2 * n,), rhs=np.r_[np.zeros(n), np.ones(n)], slots={"size_floor": np.arange(n)})


def containment_rows(lay: Layout) -> RowBlock:
    """(c_k - a_k, z_k) in SOC(m + 1) for every step: U_k inside c_k Ubar's size about its centre,
    c_k = 1 (U_k inside Ubar) unless written: the right-hand sides 'containment_cap' (N,), 1 - beta_k
    with the ancillary feedback (core.tubes.disturbance_term.tightening)."""
    width = lay.m + 1
    e = _Entries()
    e.put(width * np.arange(lay.steps), lay.a, 1.0)
    e.put(width * np.arange(lay.steps)[:, None] + 1 + np.arange(lay.m), lay.z, -1.0)
    rhs = np.zeros(width * lay.steps)
    rhs[::width] = 1.0
    return e.block("soc", (width,) * lay.steps, rhs=rhs, slots={"containment_cap": width * np.arange(lay.steps)})


def smoothness_rows(lay: Layout) -> list[RowBlock]:
    """-r <= 0 (nonnegative cone) and (r, z_{k+1} - z_k, k = 0..N-2) in SOC(1 + (N-1) m): r bounds
    ||z_{k+1} - z_k||_F (no cone with a single step)."""
    blocks = [_Entries().put(0, [lay.r], -1.0).block("nonneg", (1,))]
    if lay.steps > 1:
        diff = 1 + np.arange((lay.steps - 1) * lay.m)
        e = _Entries().put(0, [lay.r], -1.0).put(diff, lay.z[1:].ravel(), -1.0).put(diff, lay.z[:-1].ravel(), 1.0)
        blocks.append(e.block("soc", (1 + diff.size,)))
    return blocks


def deviation_bound_rows(lay: Layout, progress: bool) -> RowBlock:
    """With the progress objective -d <= 0 and -lag <= 0 (nonnegative cone; the cone of
    `progress_rows` bounds d below too); without, d = 0 and lag = 0 (zero cone): the columns are
    pinned, the program is the paper's."""
    cols = np.r_[lay.d, lay.lag.ravel()]
    e = _Entries().put(np.arange(cols.size), cols, -1.0)
    return e.block("nonneg" if progress else "zero", (cols.size,))


def progress_rows(lay: Layout) -> list[RowBlock]:
    """The progress objective's rows (docs/math.md section 17):

    (d, y - y_nominal) in SOC(1 + F N p): d bounds ||y - y_nominal||_F, how far the designed
    centres move the ego's mean position at the row times from where the goal-directed input
    would take it; and per row (f, r) the lag behind it along the goal direction g,
    g'(y_nominal - y) - lag <= 0 (nonnegative cone). Parametric: 'y_nominal' (the (F, N, p)
    nominal offsets, row-major, written into the cone's b with their sign: its rows are b - A x),
    'lag_dir' (-g per row, (f, r, p) order) and 'lag_b' (-g'y_nominal per row, (f, r) order)."""
    n = lay.y.size
    rows = 1 + np.arange(n)
    cone = _Entries().put(0, [lay.d], -1.0).put(rows, lay.y.ravel(), -1.0)
    lag_rows = np.arange(lay.lag.size)
    lag = _Entries().put(lag_rows, lay.lag.ravel(), -1.0)
    return [cone.block("soc", (1 + n,), slots={"y_nominal": rows}),
            lag.block("nonneg", (lay.lag.size,),
                      entries={"lag_dir": (np.repeat(lag_rows, lay.p), lay.y.ravel())}, slots={"lag_b": lag_rows})]


@dataclass(frozen=True, eq=False)
class Assembled:
    """The families' blocks placed in Clarabel's cone order (zero, nonnegative, second-order; in
    the order given within each), adjacent zero and nonnegative cones merged into one.

    A (rows, size) CSC with every parametric entry stored (explicit zeros: a fixed pattern), b
    (rows,), cones (Clarabel cone specs), positions: name -> indices into A.data of that
    parametric entry's values, slots: name -> rows of b."""

    A: sp.csc_matrix
    b: np.ndarray
    cones: list
    positions: dict
    slots: dict


def assemble(size: int, blocks) -> Assembled:
    """Stack RowBlocks (or lists of them) over x of length `size` (see Assembled)."""
    flat = []
    for blk in blocks:
        flat += list(blk) if isinstance(blk, (list, tuple)) else [blk]
    bad = [b.cone for b in flat if b.cone not in CONES]
    if bad:
        raise InvalidInput(f"assemble: unknown cone kinds {bad}; expected one of {CONES}")
    flat.sort(key=lambda blk: CONES.index(blk.cone))          # stable: families keep their order
    rows, cols, vals, rhs, tags, specs = [], [], [], [], [], []
    slots: dict = {}
    start = 0
    for blk in flat:
        rows.append(start + blk.rows)
        cols.append(blk.cols)
        vals.append(blk.vals)
        rhs.append(blk.rhs)
        for name, (r, c) in blk.entries.items():
            tags.append((name, start + np.asarray(r, dtype=int), np.asarray(c, dtype=int)))
        for name, r in blk.slots.items():
            if name in slots:
                raise InvalidInput(f"assemble: right-hand side {name!r} named twice")
            slots[name] = start + np.asarray(r, dtype=int)
        for s in blk.sizes:
            if blk.cone != "soc" and specs and specs[-1][0] == blk.cone:
                specs[-1][1] += s
            else:
                specs.append([blk.cone, s])
        start += blk.count
    names = [t[0] for t in tags]
    if len(set(names)) != len(names) or set(names) & set(slots):
        raise InvalidInput(f"assemble: parametric entries named twice: {names} / {sorted(slots)}")
    tag_rows = [t[1] for t in tags]
    tag_cols = [t[2] for t in tags]
    all_rows, all_cols = np.concatenate(rows + tag_rows), np.concatenate(cols + tag_cols)
    fixed = sum(len(v) for v in vals)
    values = np.concatenate(vals + [np.zeros(len(all_rows) - fixed)])
    # Number every entry (1..nnz) to find where each lands in the CSC data.
    order = sp.csc_matrix((np.arange(1.0, len(all_rows) + 1), (all_rows, all_cols)), shape=(start, size))
    if order.nnz != len(all_rows):
        raise AssertionError("control-set program assembly: two entries share a position")
    entry = order.data.astype(int) - 1
    A = order.copy()
    A.data = values[entry]
    where = np.empty(len(all_rows), dtype=int)
    where[entry] = np.arange(len(all_rows))
    positions, at = {}, fixed
    for name, r, _ in tags:
        positions[name] = where[at:at + len(r)]
        at += len(r)
    make = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT, "soc": clarabel.SecondOrderConeT}
    return Assembled(A, np.concatenate(rhs), [make[kind](s) for kind, s in specs], positions, slots)
