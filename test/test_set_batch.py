"""The direction search on sets whose term shapes are shared by many rows (SetBatch) finds what
the same search on the dense stacking of those shapes finds, and verify / the designer, which use
the shared form, agree with a dense per-row evaluation of the margins they report."""

from pathlib import Path

import numpy as np
import pytest

from reach_ca import ControlSetDesigner, load_scenario, predict_intruders
from reach_ca.core.design.directions import SetBatch, maximise_margin, maximise_margin_batch
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.design.verify import verify_separation

HEAD_ON = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head_on.yaml"


def random_shapes(rng, count, d=3):
    f = rng.normal(size=(count, d, 2))
    return np.einsum("pij,pkj->pik", f, f)


def random_parts(rng, times, classes):
    """Ego-like parts: centers (T, 3), init (T, 3, 3), classes (C, 3, 3), weights (T, 1 + C)."""
    w = rng.uniform(0.0, 1.0, size=(times, 1 + classes))
    w[:, 0] = 1.0
    w[: times // 3, 1 + classes // 2:] = 0.0          # terms not yet started
    return rng.normal(scale=3.0, size=(times, 3)), random_shapes(rng, times), random_shapes(rng, classes), w


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shared_terms_search_equals_the_dense_search(seed):
    rng = np.random.default_rng(seed)
    phases = [random_parts(rng, 7, 5 + 3 * f) for f in range(2)]     # class counts differ: padded
    intruders = [[(rng.normal(size=(7, 3)), random_shapes(rng, 7 * (1 + j)).reshape(7, 1 + j, 3, 3),
                   rng.uniform(size=(7, 1 + j))) for j in range(2)] for _ in phases]
    batch = SetBatch.join([SetBatch.ego_minus_intruders(p, i) for p, i in zip(phases, intruders)])
    # the dense stacking of the same sets, row by row
    rows = []
    for (c, init, classes, w), isets in zip(phases, intruders):
        for ic, iq, iw in isets:
            for t in range(len(c)):
                q = np.concatenate([init[t][None], iq[t], classes])
                rows.append((c[t] - ic[t], q, np.concatenate([w[t, :1], iw[t], w[t, 1:]])))
    p = max(len(q) for _, q, _ in rows)
    cd = np.stack([r[0] for r in rows])
    qd = np.stack([np.concatenate([q, np.zeros((p - len(q), 3, 3))]) for _, q, _ in rows])
    wd = np.stack([np.concatenate([w, np.zeros(p - len(w))]) for _, _, w in rows])
    starts = np.stack([-cd, rng.normal(size=cd.shape)])
    ell_s, f_s = maximise_margin_batch(batch, starts)
    ell_d, f_d = maximise_margin(cd, qd, wd, starts)
    assert batch.size == len(rows)
    np.testing.assert_allclose(f_s, f_d, rtol=1e-10, atol=1e-10)
    # the margin at the directions found, evaluated densely: the search reports what it found (to
    # 1e-9: the shapes are rank 2, and sqrt(ell'Q ell) near a null direction magnifies round-off)
    rho = np.einsum("bi,bi->b", cd, ell_s) + np.einsum(
        "bp,bp->b", wd, np.sqrt(np.maximum(np.einsum("bi,bpij,bj->bp", ell_s, qd, ell_s), 0)))
    np.testing.assert_allclose(-rho, f_s, rtol=1e-9, atol=1e-9)
    sub = np.array([0, 5, 17, len(rows) - 1])
    np.testing.assert_allclose(maximise_margin_batch(batch.rows(sub), starts[:, sub])[1], f_s[sub], rtol=1e-10,
                               atol=1e-10)


def test_verified_margins_are_the_dense_set_distances():
    """verify_separation (shared form) against the distance of the stacked sets, computed with the
    dense search at the same times."""
    sc = load_scenario(HEAD_ON)
    intr = predict_intruders(sc)
    design = ControlSetDesigner(sc.model, sc.control_bound, sc.settings).design(sc.ego_initial, intr)
    tube = ReachTube(sc.model, sc.ego_initial, design.controls)
    rep = verify_separation(tube, intr, sc.settings.separation, samples_per_step=2)
    dt = tube.controls.dt
    for phase in (0.0, dt / 2):
        ks = np.arange(0, tube.controls.steps + (phase == 0))
        ec, eq, ew = tube.stacked_sets(phase, ks, sc.model.C)
        ic, iq, iw = intr[0].stacked_sets(phase, ks)
        c, q, w = ec - ic, np.concatenate([eq, iq], axis=1), np.concatenate([ew, iw], axis=1)
        _, f = maximise_margin(c, q, w, np.stack([ic - ec]))
        at = np.searchsorted(rep.times, ks * dt + phase - 1e-12)
        np.testing.assert_allclose(rep.margins[at, 0], f - sc.settings.separation, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("exact_below", [0.1, 0.4, 0.7])
def test_a_search_stopped_early_proves_what_it_reports(exact_below):
    """With exact_below, margins below it are the full search's and those above it lower bounds
    that still clear it: each is the gap along its reported direction (so it is proven), and the
    worst margin is unchanged wherever it lies below."""
    sc = load_scenario(HEAD_ON)
    intr = predict_intruders(sc)
    design = ControlSetDesigner(sc.model, sc.control_bound, sc.settings).design(sc.ego_initial, intr)
    tube = ReachTube(sc.model, sc.ego_initial, design.controls)
    sep = sc.settings.separation
    full = verify_separation(tube, intr, sep, samples_per_step=2)
    cut = verify_separation(tube, intr, sep, samples_per_step=2, exact_below=exact_below)
    low = full.margins < exact_below
    assert low.any() and (~low).any()                    # both kinds of times are exercised
    np.testing.assert_allclose(cut.margins[low], full.margins[low], rtol=1e-9, atol=1e-9)
    assert np.all(cut.margins[~low] >= exact_below) and np.all(cut.margins <= full.margins + 1e-9)
    if full.worst_margin < exact_below:
        assert cut.worst_margin == pytest.approx(full.worst_margin, abs=1e-9)
    # The proof: the gap of the two sets along each reported direction is the reported margin.
    ks = np.arange(0, tube.controls.steps + 1)
    ec, eq, ew = tube.stacked_sets(0.0, ks, sc.model.C)
    ic, iq, iw = intr[0].stacked_sets(0.0, ks)
    at = np.searchsorted(cut.times, ks * tube.controls.dt - 1e-12)
    ell = cut.directions[at, 0]
    spread = sum(w[:, None] * np.sqrt(np.einsum("ti,tij,tj->t", ell, q, ell))[:, None]
                 for q, w in ((eq[:, i], ew[:, i]) for i in range(eq.shape[1])))
    spread = spread[:, 0] + sum(iw[:, i] * np.sqrt(np.einsum("ti,tij,tj->t", ell, iq[:, i], ell))
                                for i in range(iq.shape[1]))
    gap = np.einsum("ti,ti->t", ell, ic - ec) - spread
    np.testing.assert_allclose(gap - sep, cut.margins[at, 0], rtol=1e-7, atol=1e-7)
