"""No wall clock decides a result on the core loop (docs/campaign.md): one
campaign encounter flown twice, once as the machine is and once with every core kept busy by
CPU-burning subprocesses (started and killed here), gives the same row (store.OUTCOME_COLUMNS:
every column but the measured times) and the same logs (the true paths, and every plan's time,
level, source, verified margin, message and alerts); only the measured times differ.

The encounter: seed 7, index 115 of the default campaign (the realistic base, two intruders, a
loss of separation without the avoider), flown with the campaign's own settings. Under the former
wall-clock design deadline this is what a loaded machine could change.
"""

import os
import subprocess
import sys
from contextlib import contextmanager

import numpy as np

from reach_ca.campaign.flight import run_encounter
from reach_ca.campaign.sampling import _base_dict, sample_encounter
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.store import OUTCOME_COLUMNS

SEED, INDEX = 7, 115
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
