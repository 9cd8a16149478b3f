"""reach-ca falsify: the search space, the methods on objectives with a known answer, the
importance-sampling estimator on a known rare probability, resuming, and a written worst case
flown again from its file."""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.sampling import COUNT_PROBS, KIND_PROBS, KINDS, _base_dict
from reach_ca.campaign.falsify.methods import (
    CrossEntropySearch, MethodSettings, importance_estimate, make_method, monte_carlo_estimate,
)
from reach_ca.campaign.falsify.space import SearchSpace

ROOT = Path(__file__).resolve().parents[1]
REALISTIC = ROOT / "config" / "scenarios" / "realistic_head_on.yaml"


# ------------------------------------------------------------------ the space

def test_standard_normal_points_are_the_campaigns_draw():
    """z ~ N(0, I) gives the campaign's class mix, intruder counts and ranges, and the
    overtaking speed rule (brute-force frequencies against the stated probabilities)."""
    space = SearchSpace(_base_dict(str(REALISTIC))[0])
    rng = np.random.default_rng(3)
    cases = [space.case(rng.standard_normal(space.dim), 0, i) for i in range(3000)]
    counts = np.bincount([len(c.spec.intruders) for c in cases], minlength=4)[1:] / len(cases)
    assert np.all(np.abs(counts - COUNT_PROBS) < 4 * np.sqrt(np.asarray(COUNT_PROBS) * 0.8 / len(cases)))
    kinds = [it.kind for c in cases for it in c.spec.intruders]
    freq = np.array([kinds.count(k) for k in KINDS]) / len(kinds)
    assert np.all(np.abs(freq - KIND_PROBS) < 4 * np.sqrt(np.asarray(KIND_PROBS) / len(kinds)))
    b = space.bounds
    for c in cases:
        assert b["ego_speed"][0] <= c.spec.ego_speed <= b["ego_speed"][1]
        assert math.hypot(*c.wind[:2]) <= b["wind_speed"][1] + 1e-9
        for it, m in zip(c.spec.intruders, c.manoeuvres):
            assert b["speed"][0] <= it.speed <= b["speed"][1]
            assert 0.0 <= it.miss <= b["miss_fraction"][1] * space.separation + 1e-9
            assert np.linalg.norm(m.accel) <= b["manoeuvre_accel"][1] + 1e-9
            if it.kind == "overtaking":
                assert abs(it.speed - c.spec.ego_speed) >= b["overtaking_speed_difference"] - 1e-9
                assert abs(it.course) <= 15.0
            if it.kind == "head_on":
                assert abs(it.course) >= 165.0 and it.climb == 0.0
            if it.kind == "vertical":
                assert 10.0 <= abs(it.climb) <= 30.0
    assert 0.9 < np.mean([c.feasible for c in cases]) <= 1.0


def test_base_narrows_the_bounds_and_refuses_unknown_ones():
    base = dict(_base_dict(str(REALISTIC))[0])
    space = SearchSpace({**base, "falsify": {"bounds": {"wind_speed": [0.0, 0.0], "drop_rate": [0.0, 0.0]}}})
    rng = np.random.default_rng(0)
    for _ in range(50):
        c = space.case(rng.standard_normal(space.dim), 0, 0)
        assert c.wind == (0.0, 0.0, 0.0) and c.drop == 0.0
    with pytest.raises(InvalidInput, match="unknown dimension 'gusts'"):
        SearchSpace({**base, "falsify": {"bounds": {"gusts": [0, 1]}}})
    with pytest.raises(InvalidInput, match="low <= high"):
        SearchSpace({**base, "falsify": {"bounds": {"wind_speed": [3, 1]}}})


# ------------------------------------------------------------------ the methods

def _evaluations_to_reach(name: str, seed: int, f, dim: int, threshold: float, budget: int) -> int:
    method = make_method(name, dim, seed, MethodSettings(population=12))
    done = 0
    while done < budget:
        z = method.ask(budget - done)
        v = np.array([f(x) for x in z])
        hit = np.flatnonzero(v < threshold)
        if hit.size:
            return done + int(hit[0]) + 1
        method.tell(z, v)
        done += len(z)
    return budget + 1


def test_cma_and_cem_find_a_known_minimum_faster_than_random():
    """A sphere centred 2 sigma out in every one of 6 coordinates: the ball f < 0.5 around it
    has nominal probability about 1e-6, so uniform sampling does not reach it in 600
    evaluations; CMA-ES and the cross-entropy method do (median over 3 seeds)."""
    dim, centre = 6, np.full(6, 2.0)

    def f(z):
        return float(np.sum((z - centre) ** 2))

    runs = {m: sorted(_evaluations_to_reach(m, s, f, dim, 0.5, 600) for s in range(3)) for m in ("random", "cma", "cem")}
    assert runs["random"][1] == 601
    assert runs["cma"][1] < 600 and runs["cem"][1] < 600, runs


def _cem_estimate(seed: int, level: float, dim: int, budget: int) -> dict:
    """The estimate of P(z_0 > level) under N(0, I) by the cross-entropy stages and the final
    importance-sampling stage, as the search runs them (score level - z_0, event score < 0)."""
    cem = CrossEntropySearch(dim, seed, MethodSettings(population=100, elite=0.1), estimate=True, budget=budget)
    lw, hit, done = [], [], 0
    while done < budget:
        z = cem.ask(budget - done)
        final = cem.frozen
        score = level - z[:, 0]
        if final:
            lw.extend(cem.log_weights(z))
            hit.extend(score < 0)
        cem.tell(z, score)
        done += len(z)
    return importance_estimate(np.array(lw), np.array(hit))


def test_importance_sampling_is_unbiased_on_a_gaussian_tail_and_its_interval_covers():
    """P(z_0 > 3.5) = 2.33e-4 in 3 dimensions with 1000 evaluations a run: the mean of 40
    estimates is within 3 of its standard errors of the truth, each run's relative error is a
    few percent (plain Monte Carlo's on the same budget would be about 200 percent), and the
    95 percent intervals cover the truth in at least 34 of 40 runs."""
    truth = float(norm.sf(3.5))
    runs = [_cem_estimate(seed, 3.5, 3, 1000) for seed in range(40)]
    est = np.array([r["estimate"] for r in runs])
    assert abs(est.mean() - truth) < 3 * est.std(ddof=1) / math.sqrt(len(est))
    assert est.std(ddof=1) / truth < 0.2
    covered = sum(r["interval"][0] <= truth <= r["interval"][1] for r in runs)
    assert covered >= 34, covered
    mc = monte_carlo_estimate(0, 1000)
    assert mc["interval"][1] > 10 * truth          # what plain Monte Carlo can say on the same budget


def test_importance_estimate_without_a_hit_is_degenerate():
    out = importance_estimate(np.zeros(5), np.zeros(5, bool))
    assert out["estimate"] == 0.0 and out["degenerate"]


# ------------------------------------------------------------------ the driver, resumed

CALLS = {"n": 0, "stop_at": None}


def _synthetic(case, settings, sha, weakening=None) -> dict:
    """A test-only evaluator: the objective |z - 1.5|^2 - 1 of the case's point, no flight."""
    CALLS["n"] += 1
    if CALLS["stop_at"] is not None and CALLS["n"] >= CALLS["stop_at"]:
        raise KeyboardInterrupt
    f = float(np.sum((np.array(case.z[:4]) - 1.5) ** 2) - 1.0)
    return {"feasible": 1, "objective": f, "all_plans_safe": 1, "mitigated_margin": f,
            "declared_unsafe_in_advance": 0, "mitigated_violation": int(f < 0), "error": ""}


def _search(method: str, out: Path, resume: bool = False, stop_at=None, estimate: bool = False, budget: int = 30,
            population: int = 6) -> dict:
    from reach_ca.campaign.falsify.run import SearchSettings, falsify
    from reach_ca.campaign.settings import CampaignSettings
    CALLS.update(n=0, stop_at=stop_at)
    s = SearchSettings(method, budget, 4, estimate, MethodSettings(population=population),
                       CampaignSettings(base=str(REALISTIC)))
    return falsify(s, out, workers=0, resume=resume, evaluator=_synthetic, stream=io.StringIO())


def _rows(out: Path) -> list:
    return (out / "evaluations.csv").read_text().splitlines()


def _wait_for_evaluations(out: Path, count: int, timeout: float, alive=lambda: True) -> bool:
    """Polls the store until it holds more than `count` evaluations: True then; False when
    `timeout` (s) passes first. `alive()` is asserted on every poll (a process that must not end)."""
    import time

    deadline = time.monotonic() + timeout
    while not ((out / "evaluations.csv").exists() and len(_rows(out)) > 1 + count):
        alive()
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.parametrize("method", ["cma", "cem"])
def test_resume_continues_the_same_search(tmp_path, method):
    """Interrupted in its third generation, a torn line left behind: the resume replays the
    stored generations into the method, drops the torn line and ends with the same evaluations,
    line for line, as the search run at once."""
    full = tmp_path / "full"
    _search(method, full)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        _search(method, part, stop_at=15)
    with open(part / "evaluations.csv", "a") as fh:
        fh.write("14,cma,cma,2,1,0.5")                         # a torn write
    assert len(_rows(part)) == 1 + 14 + 1
    stopped = json.loads((part / "summary.json").read_text())      # what was there when it stopped
    assert stopped["stopped"] and stopped["evaluations"] == 14
    summary = _search(method, part, resume=True)
    assert sorted(_rows(part)[1:]) == sorted(_rows(full)[1:])
    assert CALLS["n"] == 30 - 14
    assert summary["evaluations"] == 30
    assert json.loads((part / "falsify.json").read_text())["sessions"][0]["ended"] == "interrupted"
    with pytest.raises(InvalidInput, match="differs from the stored one"):
        _search("random", part, resume=True)


def _half_plane(case, settings, sha, weakening=None) -> dict:
    """A test-only evaluator: a reported-safe loss wherever z_0 > 1 (nominal probability 0.16)."""
    f = 1.0 - float(case.z[0])
    return {"feasible": 1, "objective": f, "all_plans_safe": 1, "mitigated_margin": f,
            "declared_unsafe_in_advance": 0, "mitigated_violation": int(f < 0), "error": ""}


@pytest.mark.parametrize("method", ["random", "cma"])
def test_stop_at_loss_ends_at_the_first_loss_and_flies_nothing_after_it(tmp_path, method):
    """--stop-at-loss: the search ends once its first reported-safe loss is settled; that loss is
    the full search's first (the same k), and no point asked after it is flown."""
    from reach_ca.campaign.falsify.run import SearchSettings, falsify
    from reach_ca.campaign.settings import CampaignSettings

    def run(out, stop):
        s = SearchSettings(method, 40, 1, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)),
                           stop_at_loss=stop)
        return falsify(s, out, workers=0, evaluator=_half_plane, stream=io.StringIO())

    full = run(tmp_path / "full", False)
    first = full["first_reported_safe_loss_evaluations"]
    assert first is not None and full["evaluations"] == 40
    stopped = run(tmp_path / "stopped", True)
    assert stopped["first_reported_safe_loss_evaluations"] == first
    assert stopped["evaluations"] == first                       # nothing after the loss flew
    assert _rows(tmp_path / "stopped")[1:] == _rows(tmp_path / "full")[1:first + 1]
    again = falsify(SearchSettings(method, 40, 1, False, MethodSettings(population=6),
                                   CampaignSettings(base=str(REALISTIC)), stop_at_loss=True),
                    tmp_path / "stopped", workers=0, resume=True, evaluator=_half_plane, stream=io.StringIO())
    assert again["session_evaluations"] == 0                    # a resume of a stopped search is done


def test_estimate_refuses_stages_too_small_for_its_dimensions(tmp_path):
    with pytest.raises(InvalidInput, match="at least 430 points"):
        _search("cem", tmp_path / "small", estimate=True, budget=100, population=100)


@pytest.mark.slow
def test_estimate_runs_importance_sampling_and_monte_carlo(tmp_path):
    """--estimate: one stage of 430 points (2 d / rho in 43 dimensions), the final stage on the
    rest, plain Monte Carlo on the same budget."""
    summary = _search("cem", tmp_path / "est", estimate=True, budget=1000, population=430)
    assert summary["evaluations"] == 1000
    est = summary["estimate"]
    assert est["loss"]["monte_carlo"]["n"] == 1000
    assert est["adapt_evaluations"] == 430
    assert est["loss"]["importance_sampling"]["n"] == 570


# ------------------------------------------------------------------ a worst case, held

@pytest.mark.slow
def test_a_written_worst_case_reproduces_on_the_core_loop_and_in_design(tmp_path):
    """A flown evaluation written as a scenario file: flown again from the file alone it gives
    the same objective to the bit, and `reach-ca design FILE` the recorded design."""
    from reach_ca.commands.cli import main
    from reach_ca.campaign.falsify.report import write_worst
    from reach_ca.campaign.settings import CampaignSettings
    from reach_ca.campaign.falsify.flight import evaluate, INDEX_BASE

    settings = CampaignSettings(base=str(REALISTIC), rate=2.0, tail=1.0, extra=0.0, refine_iterations=0)
    base = _base_dict(str(REALISTIC))
    space = SearchSpace(base[0])
    z = np.random.default_rng(5).standard_normal(space.dim)
    case = space.case(z, 0, INDEX_BASE)
    assert case.feasible
    row = evaluate(case, settings, base)
    rec = {"k": 0, "method": "cma", "z": case.z, "objective": row["objective"], "feasible": 1,
           "all_plans_safe": row["all_plans_safe"]}
    (written,) = write_worst({0: rec}, tmp_path, settings, base, space, 0, 1, note=lambda s: None)
    assert written["reproduced"], written
    assert (tmp_path / "worst_1.png").stat().st_size > 10_000
    buf = io.StringIO()
    with redirect_stdout(buf):
        main(["design", written["file"], "--json"])
    got = json.loads(buf.getvalue())
    assert got["status"] == written["design_status"]
    assert got["verified_margin_m"] == written["design_verified_margin_m"]


# ------------------------------------------------------------------ on a real Dask cluster

@pytest.mark.slow
def test_a_worker_killed_mid_search_loses_no_evaluation(tmp_path):
    """A `dask scheduler` with two `dask worker --no-nanny` processes; one is SIGKILLed while it
    evaluates, a quarter into the search: the search finishes with every evaluation once, line
    for line those of the serial run."""
    import signal
    import threading

    from reach_ca.campaign.processes import LocalDaskProcesses
    from reach_ca.campaign.falsify.run import SearchSettings, falsify
    from reach_ca.campaign.falsify.synthetic import sphere
    from reach_ca.campaign.settings import CampaignSettings

    s = SearchSettings("cma", 36, 2, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)))
    falsify(s, tmp_path / "serial", workers=0, evaluator=sphere, stream=io.StringIO())
    env = {"OMP_NUM_THREADS": "1", "REACH_CA_SYNTHETIC_DELAY": "0.4"}
    seen = {}
    with LocalDaskProcesses(tmp_path / "dask", env=env) as c:
        c.start_worker()
        c.start_worker()
        c.wait_for_workers(2)
        out = tmp_path / "killed"

        def kill_a_quarter_in():
            if not _wait_for_evaluations(out, 36 // 4, 120):
                return
            seen["busy"] = c.executing(c.workers[0])
            c.workers[0].send_signal(signal.SIGKILL)
            c.workers[0].wait(10)
            seen["at"] = len(_rows(out)) - 1
            c.start_worker()

        killer = threading.Thread(target=kill_a_quarter_in)
        killer.start()
        summary = falsify(s, out, scheduler=c.address, evaluator=sphere, stream=io.StringIO())
        killer.join()
    assert seen.get("busy"), "the worker was idle when it was killed: nothing was tested"
    assert seen["at"] < 36
    assert summary["evaluations"] == 36
    assert sorted(_rows(out)[1:]) == sorted(_rows(tmp_path / "serial")[1:])


_DRIVER = """
import io, sys
from pathlib import Path
from reach_ca.campaign.falsify.methods import MethodSettings
from reach_ca.campaign.falsify.run import SearchSettings, falsify
from reach_ca.campaign.falsify.synthetic import sphere
from reach_ca.campaign.settings import CampaignSettings
s = SearchSettings(sys.argv[1], 36, 2, False, MethodSettings(population=6), CampaignSettings(base=sys.argv[2]))
falsify(s, Path(sys.argv[3]), scheduler=sys.argv[4], evaluator=sphere, stream=io.StringIO())
"""


@pytest.mark.slow
def test_a_driver_killed_on_a_cluster_resumes_the_same_search(tmp_path, method="cma"):
    """A `dask scheduler` with two `dask worker` processes; the driver (its own process) is
    SIGKILLed in its third generation, with evaluations in flight: the resume on the same cluster
    continues the same search (the same points asked, generation after generation, for the same
    seed) to the evaluations, line for line, of the search run serially at once, and flies only
    the missing ones (CMA-ES: the cross-entropy method's replay is the serial resume test's)."""
    import signal
    import subprocess
    import sys

    from reach_ca.campaign.processes import LocalDaskProcesses
    from reach_ca.campaign.falsify.run import SearchSettings, falsify
    from reach_ca.campaign.falsify.store import read_records
    from reach_ca.campaign.falsify.synthetic import sphere
    from reach_ca.campaign.settings import CampaignSettings

    s = SearchSettings(method, 36, 2, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)))
    falsify(s, tmp_path / "serial", workers=0, evaluator=sphere, stream=io.StringIO())
    out = tmp_path / "killed"
    with LocalDaskProcesses(tmp_path / "dask", env={"REACH_CA_SYNTHETIC_DELAY": "0.3"}) as c:
        c.start_worker()
        c.start_worker()
        c.wait_for_workers(2)
        driver = subprocess.Popen([sys.executable, "-c", _DRIVER, method, str(REALISTIC), str(out), c.address],
                                  start_new_session=True)
        def driving():
            assert driver.poll() is None, f"the driver ended ({driver.returncode}) before it was killed"

        assert _wait_for_evaluations(out, 12, 180, driving), "the driver did not reach its third generation"
        driver.send_signal(signal.SIGKILL)
        driver.wait(10)
        stored = len(read_records(out, SearchSpace(_base_dict(str(REALISTIC))[0]).dim))   # a torn line left out
        assert 12 <= stored < 36
        summary = falsify(s, out, scheduler=c.address, resume=True, evaluator=sphere, stream=io.StringIO())
    assert summary["evaluations"] == 36
    assert sorted(_rows(out)[1:]) == sorted(_rows(tmp_path / "serial")[1:])
    assert summary["session_evaluations"] == 36 - stored    # nothing stored is flown again
    sessions = json.loads((out / "falsify.json").read_text())["sessions"]
    assert [x["ended"] for x in sessions] == ["running", "finished"]  # the killed one never wrote its end


def test_resume_from_the_command_line_restores_the_stored_search(tmp_path):
    """`reach-ca falsify --resume DIR` rebuilds the stored search's settings (the method, its
    settings, the flight settings, a weakening, stop-at-loss), and refuses a change to them."""
    import argparse

    from reach_ca.commands import falsify as command
    from reach_ca.campaign.falsify.run import SearchSettings, falsify
    from reach_ca.campaign.falsify.synthetic import sphere
    from reach_ca.campaign.falsify.weaken import Weakening
    from reach_ca.campaign.settings import CampaignSettings

    s = SearchSettings("cem", 12, 3, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)),
                       Weakening(separation=0.5, prediction=0.25), True)
    falsify(s, tmp_path / "s", workers=0, evaluator=sphere, stream=io.StringIO())
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    assert command._search(parser.parse_args(["--resume", str(tmp_path / "s")])) == s
    with pytest.raises(InvalidInput, match="--seed 4"):
        command._search(parser.parse_args(["--resume", str(tmp_path / "s"), "--seed", "4"]))
    with pytest.raises(InvalidInput, match="--weaken"):
        command._search(parser.parse_args(["--resume", str(tmp_path / "s"), "--weaken", "separation=0.5"]))


# ------------------------------------------------------------------ the weakened avoider

def test_weakening_is_parsed_checked_and_applied_to_the_avoider_only():
    """--weaken: factors in (0, 1] by name; the prediction factor scales the intruders' accel_sigma
    the tracks carry (the separation factor the avoider's designed, model-error inflated,
    separation: the next test); as shipped nothing changes."""
    from reach_ca.campaign.falsify.weaken import NONE, Weakening, weakened_scenario_dict

    w = Weakening.parse("separation=0.4, prediction=0.05")
    assert (w.separation, w.prediction, w.active) == (0.4, 0.05, True)
    assert not NONE.active and Weakening.parse("") == NONE
    for bad in ("separation=0", "prediction=1.5", "separation=x", "margin=0.5", "separation"):
        with pytest.raises(InvalidInput, match="--weaken"):
            Weakening.parse(bad)
    d = {"intruders": [{"id": "a", "accel_sigma": 0.3}, {"id": "b", "accel_sigma": 0.2}]}
    assert [it["accel_sigma"] for it in weakened_scenario_dict(d, w)["intruders"]] == pytest.approx([0.015, 0.01])
    assert weakened_scenario_dict(d, NONE) is d and d["intruders"][0]["accel_sigma"] == 0.3


@pytest.mark.slow
def test_the_weakened_separation_is_the_avoiders():
    from reach_ca.campaign.falsify.flight import search_avoider
    from reach_ca.campaign.falsify.weaken import NONE, Weakening
    from reach_ca.campaign.settings import CampaignSettings
    from reach_ca.core.scenarios.scenario import load_scenario
    from reach_ca.core.sim.closed_loop import inflated_design

    w = Weakening(separation=0.4, prediction=0.05)
    scenario = load_scenario(REALISTIC)
    full = inflated_design(scenario)[0].separation
    assert full >= scenario.settings.separation
    got = search_avoider(scenario, CampaignSettings(), w).settings.design.separation
    assert got == pytest.approx(0.4 * full)
    assert search_avoider(scenario, CampaignSettings(), NONE).settings.design.separation == full


def test_a_weakened_search_says_so_and_writes_no_campaign_rows(tmp_path):
    from reach_ca.campaign.engine import SerialEngine
    from reach_ca.campaign.falsify.run import FalsifyRun, SearchSettings, falsify
    from reach_ca.campaign.falsify.synthetic import sphere
    from reach_ca.campaign.falsify.weaken import Weakening
    from reach_ca.campaign.settings import CampaignSettings

    stream = io.StringIO()
    s = SearchSettings("random", 6, 0, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)),
                       Weakening(separation=0.5))
    summary = falsify(s, tmp_path / "w", workers=0, evaluator=sphere, stream=stream)
    assert summary["weakening"] == {"separation": 0.5, "prediction": 1.0}
    assert "WEAKENED avoider" in stream.getvalue()
    shipped = SearchSettings("random", 6, 0, False, MethodSettings(population=6), CampaignSettings(base=str(REALISTIC)))
    weak = FalsifyRun(s, tmp_path / "w2", SerialEngine(), evaluator=sphere, stream=io.StringIO())
    assert weak.writer is None                      # a weakened avoider's flights never become campaign rows
    assert FalsifyRun(shipped, tmp_path / "s", SerialEngine(), evaluator=sphere, stream=io.StringIO()).writer is not None


@pytest.mark.slow
def test_a_weakened_avoiders_loss_reproduces_from_its_file():
    """A reported-safe loss the search found on the weakened avoider (separation times 0.4,
    prediction times 0.05; CMA-ES seed 0, its first evaluation), written as a scenario file:
    flown again from the file, the weakening applied from it, it is still a reported-safe loss
    within 1 mm of the recorded objective (the bit-exact replay is the test of a file written and
    replayed by one version: numerical changes elsewhere move a kept file by micrometres)."""
    import yaml
    from reach_ca.campaign.falsify.flight import replay_file

    path = ROOT / "test" / "falsify" / "weakened_loss.yaml"
    case = yaml.safe_load(path.read_text())["falsify"]["case"]
    assert case["flight"]["weaken"] == {"separation": 0.4, "prediction": 0.05}
    got = replay_file(path)
    assert got["objective"] < 0 and got["all_plans_safe"]
    assert got["objective"] == pytest.approx(case["objective"], abs=1e-3)
