"""The campaign on Dask distributed with real processes: a `dask scheduler` and two `dask worker`
processes on 127.0.0.1, the campaign driver run as the `reach-ca` CLI in a subprocess. A worker
SIGKILLed mid-run, a driver interrupted (SIGINT) and resumed, a torn last line, a shard (--first)
and the merge of directories must all give the rows of a serial run, row for row (the columns
that are not wall times, store.OUTCOME_COLUMNS), each index once, none missing.

Cheap settings (as test_campaign.py keeps flights cheap): 2 Hz plans, no refinement, 1 s tail, no
extra mitigated time, closest approach in [3.5, 3.6] s: about 0.5 s per encounter on an idle core,
0.8 to 1 s with the machine shared. N = 24 encounters per run: with 40 this file took 142 s on the
shared 2 cores (the serial reference, the killed run, the interrupted run and its resume each fly
them all), with 24 it stays near a minute and a half.
"""

import csv
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from reach_ca import campaign as cm
from reach_ca.campaign.processes import LocalDaskProcesses, stop as _stop
from reach_ca.campaign.store import read_rows, same_outcome

pytestmark = pytest.mark.slow  # campaigns on real Dask processes

N = 24
SEED = 21
# The paper's base: its encounters are the cheapest to fly (the engine, not the vehicle, is tested).
PAPER_BASE = str(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head_on.yaml")
SETTINGS = cm.CampaignSettings(rate=2.0, refine_iterations=0, tail=1.0, extra=0.0, cpa_min=3.5, cpa_max=3.6,
                               base=PAPER_BASE)
CHEAP = ["--rate", "2", "--refine-iterations", "0", "--tail", "1", "--extra", "0", "--cpa-min", "3.5",
         "--cpa-max", "3.6", "--base", PAPER_BASE]
BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
       "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A `dask scheduler` and two `dask worker --no-nanny` processes (a SIGKILL kills the worker
    itself, not a nanny that would restart it) on 127.0.0.1, always terminated and reaped."""
    c = LocalDaskProcesses(tmp_path_factory.mktemp("dask"), env=ENV)
    try:
        c.start_worker()
        c.start_worker()
        c.wait_for_workers(2)
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def serial(tmp_path_factory) -> Path:
    """The campaign directory of the serial run (in this process, no Dask) of encounters 0..N-1."""
    out = tmp_path_factory.mktemp("serial")
    cm.campaign(N, SEED, 0, out, SETTINGS, progress=False)
    return out


@pytest.fixture(scope="module")
def reference(serial) -> dict:
    """The serial run's rows as read back: {index: row}."""
    rows = read_rows(serial / "encounters.csv").rows
    assert sorted(r["index"] for r in rows) == list(range(N))
    return {r["index"]: r for r in rows}


def _driver(out: Path, *extra: str, scheduler: str | None = None) -> subprocess.Popen:
    cmd = [str(BIN / "reach-ca"), "campaign", "--progress", "lines", "--progress-every", "5", *extra]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    err = open(out.parent / f"{out.name}.stderr", "ab")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=ENV, start_new_session=True)
    err.close()
    return proc


def _stderr(out: Path) -> str:
    return (out.parent / f"{out.name}.stderr").read_text(errors="replace")


def _rows_on_disk(path: Path) -> int:
    try:
        return max(0, path.read_bytes().count(b"\n") - 1)
    except FileNotFoundError:
        return 0


def _wait_rows(proc: subprocess.Popen, path: Path, k: int, timeout: float = 90.0) -> int:
    deadline = time.monotonic() + timeout
    while (got := _rows_on_disk(path)) < k:
        assert proc.poll() is None, f"the driver ended (rc {proc.returncode}) with {got} rows, before {k}"
        assert time.monotonic() < deadline, f"only {got} rows after {timeout} s"
        time.sleep(0.05)
    return got


def _finish(proc: subprocess.Popen, timeout: float = 120.0) -> int:
    try:
        return proc.wait(timeout)
    finally:
        _stop(proc)


def _assert_same_rows(directory: Path, reference: dict, indices) -> None:
    """encounters.csv in `directory` holds each of `indices` exactly once, nothing else, and every
    row equals the serial run's in every OUTCOME_COLUMN."""
    with open(directory / "encounters.csv", newline="") as fh:
        listed = [int(r["index"]) for r in csv.DictReader(fh)]
    assert len(listed) == len(set(listed)), f"duplicate rows: {sorted(i for i in set(listed) if listed.count(i) > 1)}"
    assert sorted(listed) == sorted(indices), f"missing {sorted(set(indices) - set(listed))}, " \
                                              f"extra {sorted(set(listed) - set(indices))}"
    got = read_rows(directory / "encounters.csv")
    assert got.torn is None
    for r in got.rows:
        diff = same_outcome(r, reference[r["index"]])
        assert not diff, f"encounter {r['index']} differs from the serial run in {diff}"


def _expected_rc(reference: dict) -> int:
    rows = list(reference.values())
    if any(r["error"] for r in rows):
        return 3
    return 1 if any(r["all_plans_safe"] and r["mitigated_violation"] for r in rows) else 0


@contextmanager
def _quarter_of_a_run(cluster, out: Path):
    """The driver of encounters 0..N-1 on `cluster`, once a quarter of the rows are on disk; it is
    stopped and reaped on the way out in any case."""
    proc = _driver(out, "--encounters", str(N), "--seed", str(SEED), "--out", str(out), *CHEAP,
                   scheduler=cluster.address)
    try:
        _wait_rows(proc, out / "encounters.csv", N // 4)
        yield proc
    finally:
        _stop(proc)


def test_a_worker_killed_mid_run_loses_nothing_and_counts_nothing_twice(cluster, reference, tmp_path):
    out = tmp_path / "killed"
    with _quarter_of_a_run(cluster, out) as proc:
        victim = cluster.workers[0]
        busy = cluster.executing(victim)
        victim.send_signal(signal.SIGKILL)
        victim.wait(10)
        at = _rows_on_disk(out / "encounters.csv")
        assert busy, "the worker was idle when it was killed: nothing was tested"
        assert at < N, "the campaign finished before the worker was killed: nothing was tested"
        cluster.start_worker()                       # the next tests have two workers again
        rc = _finish(proc)
    assert rc == _expected_rc(reference), _stderr(out)
    _assert_same_rows(out, reference, range(N))
    cluster.wait_for_workers(2)


def test_an_interrupted_driver_resumes_to_the_same_rows(cluster, reference, tmp_path):
    out = tmp_path / "interrupted"
    with _quarter_of_a_run(cluster, out) as proc:
        proc.send_signal(signal.SIGINT)
        rc = _finish(proc, 60)
    assert rc == 130, _stderr(out)
    assert f"--resume {out}" in _stderr(out)
    partial = read_rows(out / "encounters.csv")
    assert partial.torn is None and N // 4 <= len(partial.rows) < N
    # Resumed: only --resume (the seed, count and settings come from campaign.json).
    proc = _driver(out, "--resume", str(out), scheduler=cluster.address)
    rc = _finish(proc)
    assert rc == _expected_rc(reference), _stderr(out)
    assert f"{N - len(partial.rows)} of {N} encounters to fly" in _stderr(out)
    _assert_same_rows(out, reference, range(N))
    # A shard (--first) flies the same encounters on the cluster, and merges with the full run:
    # its identical duplicates count once.
    shard = tmp_path / "shard"
    k = N // 4
    proc = _driver(shard, "--encounters", str(k), "--first", str(N - k), "--seed", str(SEED), "--out", str(shard),
                   *CHEAP, scheduler=cluster.address)
    assert _finish(proc) in (0, 1), _stderr(shard)
    _assert_same_rows(shard, reference, range(N - k, N))
    merged = cm.report([out, shard], tmp_path / "merged")
    assert merged["encounters"] == N and merged["duplicates_dropped"] == k and merged["missing"] == 0
    alone = cm.report([out])
    for key in ("nominal_violations", "mitigated_violations", "reported_safe", "declared_unsafe_in_advance",
                "risk_ratio"):
        assert merged[key] == alone[key], key


def test_a_torn_last_line_is_dropped_and_its_encounter_flown_again(serial, reference, tmp_path):
    """A copy of the serial run with its last line cut mid-line, as a crash during the write leaves
    it; resumed serially (the resume logic hands the engine only the indices to fly)."""
    out = tmp_path / "torn"
    out.mkdir()
    for name in ("campaign.json", "encounters.csv"):
        (out / name).write_bytes((serial / name).read_bytes())
    data = (out / "encounters.csv").read_bytes()
    last = data.rstrip(b"\n").rsplit(b"\n", 1)[1]
    lost = int(last.split(b",", 1)[0])
    (out / "encounters.csv").write_bytes(data[:len(data) - len(last) // 2 - 1])       # cut mid-line
    assert read_rows(out / "encounters.csv").torn is not None
    err = tmp_path / "torn.stderr"
    with open(err, "w") as fh:
        rc = subprocess.run([str(BIN / "reach-ca"), "campaign", "--resume", str(out), "--workers", "0",
                             "--progress", "lines"], stdout=subprocess.DEVNULL, stderr=fh, env=ENV,
                            timeout=120).returncode
    text = err.read_text()
    assert rc == _expected_rc(reference), text
    assert "torn write" in text and f"1 of {N} encounters to fly" in text
    _assert_same_rows(out, reference, range(N))
    assert read_rows(out / "encounters.csv").rows[-1]["index"] == lost


# ------------------------------------------------------------------------ refusals (no flights)

def _campaign_dir(tmp_path: Path, rows: list[dict]) -> Path:
    from reach_ca.campaign.store import Manifest, RowWriter, base_sha256, write_manifest
    out = tmp_path / "dir"
    out.mkdir()
    write_manifest(out, Manifest(SEED, 0, 4, SETTINGS, base_sha256(PAPER_BASE)))
    w = RowWriter(out / "encounters.csv", 0, set())
    for r in rows:
        assert w.write(r)
    assert not w.write(rows[0])                     # an index already written is not written again
    w.close()
    return out


def _fake(i: int) -> dict:
    return {c: "" for c in cm.CSV_COLUMNS} | {"index": i, "seed": SEED, "error": "RuntimeError: line\nbreak"}


def test_resume_refuses_other_settings_and_a_damaged_file(tmp_path, capsys):
    from reach_ca.commands.cli import main
    out = _campaign_dir(tmp_path, [_fake(0), _fake(1)])
    lines = (out / "encounters.csv").read_text().splitlines()
    assert len(lines) == 3, "a row with a newline in a text field must stay one line"
    assert main(["campaign", "--resume", str(out), "--rate", "3", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "settings.rate: stored 2.0, given 3.0" in err
    assert main(["campaign", "--resume", str(out), "--seed", str(SEED + 1), "--workers", "0"]) == 2
    assert "seed: stored 21, given 22" in capsys.readouterr().err
    assert main(["campaign", "--out", str(out), "--workers", "0"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["campaign", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2", "--out", str(tmp_path)]) == 2
    assert "give one of the two" in capsys.readouterr().err
    assert main(["campaign", "--scheduler", "localhost", "--out", str(tmp_path)]) == 2
    # A damaged line that is not the last one is not a torn write: an error, nothing appended.
    (out / "encounters.csv").write_text("\n".join([lines[0], lines[1][:10], lines[2]]) + "\n")
    assert main(["campaign", "--resume", str(out), "--workers", "0"]) == 2
    assert "line 2 is damaged" in capsys.readouterr().err
    # Two drivers on one directory: the second is refused.
    from reach_ca.campaign.store import DirectoryLock
    lock = DirectoryLock(out)
    try:
        with pytest.raises(Exception, match="another campaign driver"):
            cm.campaign(4, SEED, 0, out, SETTINGS, progress=False, resume=True)
    finally:
        lock.release()


def test_report_refuses_differing_duplicates_and_other_settings(tmp_path):
    a = _campaign_dir(tmp_path, [_fake(0), _fake(1)])
    b = tmp_path / "b"
    b.mkdir()
    (b / "campaign.json").write_bytes((a / "campaign.json").read_bytes())
    other = _fake(1) | {"error": "RuntimeError: something else"}
    with open(b / "encounters.csv", "w") as fh:
        from reach_ca.campaign.store import format_row
        fh.write(format_row(dict(zip(cm.CSV_COLUMNS, cm.CSV_COLUMNS))) + format_row(other))
    with pytest.raises(Exception, match="encounter 1 of seed 21 is in .* with different results"):
        cm.report([a, b], tmp_path / "m")
    with pytest.raises(Exception, match="--out DIR is required"):
        cm.report([a, b])
    with pytest.raises(Exception, match="would be overwritten"):
        cm.report([a, b], a)
    text = (b / "campaign.json").read_text().replace('"rate": 2.0', '"rate": 4.0')
    (b / "campaign.json").write_text(text)
    with pytest.raises(Exception, match="settings.rate"):
        cm.report([a, b], tmp_path / "m")


def test_progress_lines_when_not_a_terminal():
    import io
    from reach_ca.campaign.progress import Counts, Progress
    buf = io.StringIO()
    counts = Counts()
    p = Progress(5, 1, "auto", every=2, stream=buf, counts=counts)
    assert p.mode == "lines"
    for _ in range(4):
        counts.add({"nominal_violation": 1, "mitigated_violation": 0, "all_plans_safe": 1, "error": ""})
        p.update({})
    lines = buf.getvalue().splitlines()
    assert [ln.split()[1] for ln in lines] == ["3/5", "5/5"]
    assert "nominal viol 4, mitigated viol 0, reported safe 4" in lines[-1]
