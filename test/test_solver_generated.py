"""The design program's generated solver (core.design.solver_generated, docs/math.md section 6).

References: Clarabel on the program as assembled (the split of long cones must not move the
optimum; the generated solver must find Clarabel's optimum), and an independent reference optimum
written with CVXPY in test_program.py. The compile-heavy test builds the solver of a small
program (N = 4) into a temporary cache and is marked slow.
"""

import logging

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from reach_ca.core.design import solver_generated as gen
from reach_ca.core.design.program import ControlSetProgram
from test_program import J, M, random_lifts, random_numbers, reference_optimum

MAKE = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT, "soc": clarabel.SecondOrderConeT}


def _clarabel(q, A, b, cones):
    s = clarabel.DefaultSettings()
    s.verbose, s.presolve_enable = False, False
    n = A.shape[1]
    r = clarabel.DefaultSolver(sp.csc_matrix((n, n)), q, A, b, [MAKE[k](d) for k, d in cones], s).solve()
    assert str(r.status) == "Solved"
    return float(r.obj_val), np.asarray(r.x)


def _program(seed=1, **kw):
    lifts = random_lifts(seed)
    prog = ControlSetProgram(lifts, M, J, **kw)
    prog.solve(*random_numbers(10 + seed, lifts))      # writes the numbers into A, b, q
    return lifts, prog


@pytest.mark.parametrize("chunk", [1, 2])
def test_splitting_long_cones_leaves_the_optimum_where_it_was(chunk):
    """||v|| <= u as an outer cone over chunk norms: Clarabel finds the same optimum and the same
    x on the original columns, on a program whose smoothness cone is long enough to be split."""
    _, prog = _program(2)
    impl = prog._impl
    kinds = tuple(gen._kind(c) for c in impl.cones)
    split = gen.split_cones(impl.A, kinds, chunk)
    longest = max(d for k, d in kinds if k == "soc")          # the smoothness cone, 1 + (N - 1) m = 7
    assert split.extra == -(-(longest - 1) // chunk) and len(split.cones) == len(kinds) + split.extra
    obj, x = _clarabel(impl.q, impl.A, impl.b, kinds)
    A2 = sp.csc_matrix((split.values(impl.A.data), split.pattern.indices, split.pattern.indptr),
                       shape=split.pattern.shape)
    obj2, x2 = _clarabel(np.r_[impl.q, np.zeros(split.extra)], A2, split.rhs(impl.b), split.cones)
    assert obj2 == pytest.approx(obj, abs=1e-7)
    lay = impl.layout
    np.testing.assert_allclose(x2[lay.a], x[lay.a], atol=1e-5)


def test_the_cache_key_is_the_structure():
    """Same pattern and cones: one key (numbers do not matter); another pattern: another key."""
    _, one = _program(1)
    _, two = _program(3)
    key = gen.Structure.of(one._impl.A, one._impl.cones).key
    assert gen.Structure.of(two._impl.A, two._impl.cones).key == key
    lifts = random_lifts(1)
    other = ControlSetProgram(lifts, M, J + 1)
    assert gen.Structure.of(other._impl.A, other._impl.cones).key != key


def test_without_the_generator_the_program_solves_on_clarabel_and_says_so_once(monkeypatch, caplog):
    """'generated' asked for where it cannot be built: Clarabel solves, the diagnostics name the
    fallback and why, and the log says it once however many programs fall back."""
    monkeypatch.setattr(gen, "generator_available", lambda: "no C compiler found (gcc, cc or $CC)")
    monkeypatch.setattr(gen, "_SAID", set())
    lifts = random_lifts(4)
    numbers = random_numbers(14, lifts)
    expected = reference_optimum(lifts, *numbers)[0]
    with caplog.at_level(logging.WARNING, logger="reach_ca.solver"):
        progs = [ControlSetProgram(lifts, M, J, solver="generated") for _ in range(3)]
        sols = [p.solve(*numbers) for p in progs]
    assert all(s.objective == pytest.approx(expected, rel=1e-6) for s in sols)
    values = progs[0].solver_values()
    assert values["solver requested"] == "generated" and values["solver"] == "clarabel"
    assert "no C compiler" in values["solver fallback"]
    assert sum("no C compiler" in r.getMessage() for r in caplog.records) == 1


def test_clarabel_is_the_default_and_declares_no_fallback():
    _, prog = _program(5)
    assert prog.solver_values() == {"solver requested": "clarabel", "solver": "clarabel", "solver fallback": "",
                                    "solver fallback solves": 0}


@pytest.mark.slow
@pytest.mark.skipif(gen.generator_available() is not None, reason=f"{gen.generator_available()}")
def test_the_generated_solver_finds_clarabels_optimum_is_cached_and_hands_back_failures(tmp_path, monkeypatch):
    """Built once into the cache (a second program of the same structure loads it at once), it
    matches Clarabel's optimum and the reference on fresh numbers, and an instance it does not
    solve is solved by Clarabel, counted on the diagnostics."""
    monkeypatch.setenv("REACH_CA_CACHE", str(tmp_path))
    lifts = random_lifts(6)
    prog = ControlSetProgram(lifts, M, J, solver="generated")
    prog._impl.dispatch.wait = True                     # build now, not in the background
    first = prog.solve(*random_numbers(16, lifts))
    assert first.status.endswith("(generated)") and prog.solver_values()["solver"] == "generated"
    again = ControlSetProgram(lifts, M, J, solver="generated")
    assert again._impl.dispatch.ready(again._impl.q, again._impl.A.data, again._impl.b) is not None
    clar = ControlSetProgram(lifts, M, J)
    for seed in (17, 18, 19):
        numbers = random_numbers(seed, lifts)
        got, ref = again.solve(*numbers), clar.solve(*numbers)
        assert got.status.endswith("(generated)")
        assert got.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-7)
        assert got.objective == pytest.approx(reference_optimum(lifts, *numbers)[0], rel=1e-5)
    solver = again._impl.dispatch._solver
    monkeypatch.setattr(solver, "solve", lambda *a: ("numerical problems", np.zeros(1), 0.0, 0))
    numbers = random_numbers(20, lifts)
    handed = again.solve(*numbers)
    assert handed.status == "Solved" and again.solver_values()["solver"] == "clarabel"
    assert again.solver_values()["solver fallback solves"] == 1
    assert handed.objective == pytest.approx(clar.solve(*numbers).objective, rel=1e-9)


def test_the_scenario_file_chooses_the_solver_and_a_wrong_name_is_refused():
    """`design: solver:` in a scenario reaches the designer's programs; a name that is not a solver
    is refused with the choices."""
    import yaml

    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.core.scenarios.scenario import scenario_from_dict
    from test_program import HEAD_ON, SCENARIOS

    data = yaml.safe_load(HEAD_ON.read_text())
    data.setdefault("design", {})["solver"] = "generated"
    assert scenario_from_dict(data, SCENARIOS).settings.solver == "generated"
    data["design"]["solver"] = "osqp"
    with pytest.raises(InvalidInput, match="solver: expected one of .*clarabel.*generated"):
        scenario_from_dict(data, SCENARIOS)
