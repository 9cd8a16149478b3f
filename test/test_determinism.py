"""No wall clock decides a result on the core loop (docs/campaign.md): one
campaign encounter flown twice, once as the machine is and once with every core kept busy by
CPU-burning subprocesses (started and killed here), gives the same row (store.OUTCOME_COLUMNS:
every column but the measured times) and the same logs (the true paths, and every plan's time,
level, source, verified margin, message and alerts); only the measured times differ.

The encounter: seed 7, index 115 of the default campaign (the realistic base, two intruders, a
loss of separation without the avoider), flown with the campaign's own settings. With a
wall-clock deadline of 0.03 s instead, the same two flights were seen to differ (plan messages
from t = 0.25 s on), so the comparison does see a load that changes a flight.

And the designer itself (core.design.refinement.Budget): under a clock that jumps 1000 s at every
reading it designs exactly what it designs under the real one, budgeted in solves or not at all.
"""

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from reach_ca.campaign.flight import run_encounter
from reach_ca.campaign.sampling import _base_dict, sample_encounter
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.store import OUTCOME_COLUMNS
from reach_ca.core.base.errors import SolverFailure
from reach_ca.core.design.designer import ControlSetDesigner
from reach_ca.core.scenarios.encounter import predict_intruders
from reach_ca.core.scenarios.scenario import load_scenario

pytestmark = pytest.mark.slow  # flights beside CPU-burning processes

SEED, INDEX = 7, 115
HEAD_ON = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head_on.yaml"
TIMING_KEYS = ("solve", "update")          # what a plan's log measures rather than decides
BURN = "import sys\nprint('burning', flush=True)\nwhile True:\n    pass\n"


@contextmanager
def _busy(n: int):
    """n CPU-burning Python processes, each known to be running (it has said so) before the body
    runs, and killed and reaped after it; the body fails if one of them died early."""
    procs = [subprocess.Popen([sys.executable, "-c", BURN], stdout=subprocess.PIPE, text=True) for _ in range(n)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "burning", f"burner {p.pid} did not start (rc {p.poll()})"
        yield procs
        assert all(p.poll() is None for p in procs), "a burner ended before the flight did: no load was tested"
    finally:
        for p in procs:
            p.kill()
            p.wait(10)
            p.stdout.close()


def _fly(settings: CampaignSettings) -> dict:
    base = _base_dict(settings.base)
    spec = sample_encounter(SEED, INDEX, float(base[0]["separation"]), settings)
    row = run_encounter(spec, settings, base, keep_logs=True)
    assert not row["error"], row.get("traceback")
    return row


def _same_logs(a: dict, b: dict) -> list[str]:
    """Where two flights' logs differ (the plans' measured times not compared)."""
    out = []
    for name in ("nominal", "mitigated"):
        for i, (x, y) in enumerate(zip(a[name], b[name])):
            if not np.array_equal(x, y):
                out.append(f"{name} array {i}")
    if len(a["plans"]) != len(b["plans"]):
        return out + [f"plans: {len(a['plans'])} against {len(b['plans'])}"]
    for p, q in zip(a["plans"], b["plans"]):
        keys = sorted((set(p) | set(q)) - set(TIMING_KEYS))
        diff = [k for k in keys if p.get(k) != q.get(k)]
        if diff:
            out.append(f"plan at t = {p['t']:.2f}: {diff}")
    return out + (["intruders"] if a["intruders"] != b["intruders"] else [])


def test_an_encounter_flown_on_a_busy_machine_gives_the_same_row_and_logs():
    settings = CampaignSettings()
    assert settings.deadline is None, "the campaign's designs must be budgeted in solves, not wall time"
    quiet = _fly(settings)
    with _busy(os.cpu_count() or 2):
        busy = _fly(settings)
    assert int(quiet["nominal_violation"]) == 1 and int(quiet["plans"]) > 10, "the encounter must need the avoider"
    assert sum(p["source"] == "designed" for p in quiet["logs"]["plans"]) > 10
    # Compared at full precision (repr), not as the CSV writes them.
    diff = [c for c in OUTCOME_COLUMNS if repr(quiet.get(c, "")) != repr(busy.get(c, ""))]
    assert not diff, f"the row differs under load in {diff}: {[(quiet.get(c), busy.get(c)) for c in diff[:4]]}"
    diff = _same_logs(quiet["logs"], busy["logs"])
    assert not diff, f"the logs differ under load: {diff[:8]}"


class _JumpingClock:
    """A time.perf_counter that jumps 1000 s at every reading: a decision taken on it trips."""

    def __init__(self):
        self.now, self.reads = 0.0, 0

    def __call__(self) -> float:
        self.now += 1000.0
        self.reads += 1
        return self.now


def _head_on_design(**budget):
    sc = load_scenario(HEAD_ON)
    designer = ControlSetDesigner(sc.model, sc.control_bound, sc.settings)
    return designer.design(sc.ego_initial, predict_intruders(sc), **budget)


def _same_design(a, b) -> bool:
    return (np.array_equal(a.controls.centers, b.controls.centers) and np.array_equal(a.controls.alpha, b.controls.alpha)
            and a.history == b.history and a.solutions == b.solutions and a.cut == b.cut)


def test_a_design_budgeted_in_solves_decides_nothing_on_the_clock(monkeypatch):
    """The designer under a clock that jumps 1000 s at every reading designs exactly what it
    designs under the real one, with no budget and with a solve budget that cuts the refinement;
    given a wall-clock deadline it does read that clock (and, here, gives up before solving)."""
    free = _head_on_design()
    counted = _head_on_design(max_solves=2)
    assert free.solutions > 2 and not free.refinement_cut, "the design must refine: nothing was tested"
    assert counted.solutions == 2 and counted.cut.startswith("solve budget: 2 of 2 solves spent"), counted.cut
    clock = _JumpingClock()
    monkeypatch.setattr(time, "perf_counter", clock)
    assert _same_design(_head_on_design(), free)
    assert _same_design(_head_on_design(max_solves=2), counted)
    assert clock.reads > 0, "the clock was never read: the jumps tested nothing"
    with pytest.raises(SolverFailure, match="deadline passed"):
        _head_on_design(deadline=0.2)
