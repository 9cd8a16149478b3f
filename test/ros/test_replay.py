"""Recorded flights replay as regression tests (docs/recording.md).

test/ros/data/bags/ holds two reference recordings made by `reach-ca demo --record` (3 s each of the
paper's head-on encounter at the torque level, and of the realistic head-on at the attitude
level). Replaying one feeds its odometry and tracks into a fresh avoider on the recorded clock;
every tube the avoider designed then must come out again within the stated tolerance (1e-3 of
the bound's semi-axis on q_k, 1e-3 on alpha_k) with the same level and source. A change to the
design, the prediction, the check or the node's handling of its inputs that alters the tubes
fails here, naming the plans that differ.
"""

from pathlib import Path

import pytest
import yaml

from reach_ca.commands import cli
from reach_ca.commands.replay import DEFAULT_TOLERANCE, replay

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

BAGS = Path(__file__).resolve().parent / "data" / "bags"
REFERENCES = ("head_on", "realistic_head_on")
# What a reference recording must hold to be replayed and looked at (Foxglove, ros2 bag play).
TOPICS = {"/odom", "/intruders", "/clock", "/control_set", "/control_set/shape", "/diagnostics", "/cmd",
          "/truth/ego", "/truth/intruders"}


@pytest.mark.parametrize("name", REFERENCES)
def test_the_reference_recordings_open_with_the_library_reader(name):
    """Every message of every topic deserialises with rosbags' own typestore (no ROS involved),
    from the bag directory and from the .mcap file alone (what Foxglove opens); small files."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = BAGS / name
    mcap = next(bag.glob("*.mcap"))
    assert sum(f.stat().st_size for f in bag.iterdir()) < 300_000
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert TOPICS <= {c.topic for c in reader.connections}
        assert all(c.msgdef.data for c in reader.connections), "every schema is in the file"
        counts = {}
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    assert counts["/control_set"] >= 20 and counts["/odom"] >= 20
    with Reader(mcap) as alone:
        assert sum(1 for _ in alone.messages()) == sum(counts.values())


@pytest.mark.parametrize("name", REFERENCES)
def test_replaying_a_reference_recording_reproduces_its_tubes(name, record_property):
    report = replay(BAGS / name)
    compared = [c for c in report.comparisons if c.replayed is not None]
    record_property("max_dq", report.max_dq)
    record_property("max_dalpha", report.max_dalpha)
    record_property("wall_time_s", round(report.wall_time, 2))
    assert report.tolerance == DEFAULT_TOLERANCE
    assert len(compared) == len(report.comparisons) >= 20, "every recorded design has its replayed plan"
    assert report.reproduced, "\n" + "\n".join(
        f"t = {c.start:.3f} s: recorded {c.recorded}, replayed {c.replayed}, dq {c.dq:.2e}, dalpha {c.dalpha:.2e}"
        for c in report.disagreements)
    assert report.max_dq <= DEFAULT_TOLERANCE and report.max_dalpha <= DEFAULT_TOLERANCE


def test_a_change_that_alters_the_tubes_fails_the_replay(tmp_path, capsys):
    """The same recording replayed into an avoider that keeps 1.3 m instead of 1 m: the designs
    differ, and `reach-ca replay` says so and exits 1."""
    src = Path(cli.__file__).resolve().parents[2] / "config" / "scenarios" / "head_on.yaml"
    data = yaml.safe_load(src.read_text())
    data["separation"] = 1.3
    data["vehicle_file"] = str(src.parent / data["vehicle_file"])
    changed = tmp_path / "head_on_1.3m.yaml"
    changed.write_text(yaml.safe_dump(data))
    code = cli.main(["replay", str(BAGS / "head_on"), "--scenario", str(changed)])
    out = capsys.readouterr().out
    assert code == 1, out
    assert "DIFFERENT" in out and "differs at t = " in out


def test_replay_refuses_what_is_not_a_bag(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a rosbag2 bag" in err and "metadata.yaml" in err


def test_the_demo_records_every_topic_and_its_recording_replays(tmp_path, capsys):
    """`reach-ca demo --record` over DDS: every topic of the flight is in the bag (the RViz
    outlines too: the recorder subscribing makes the avoider publish them), with what was flown
    in its metadata; the bag replays within the tolerance."""
    from reach_ca.commands.recording import read_bag

    bag = tmp_path / "flight"
    code = cli.main(["demo", str(Path(cli.__file__).resolve().parents[2] / "config" / "scenarios" / "head_on.yaml"),
                     "--out", str(tmp_path / "out"), "--duration", "1.5", "--no-nominal",
                     "--avoider-param", "deadline=5.0", "--avoider-param", "max_future=0.5", "--record", str(bag)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"recorded           {bag}" in out
    recording = read_bag(bag, topics={"/avoider/tubes", "/odom"})
    assert {"/avoider/tubes", "/odom"} <= set(recording.counts), recording.counts
    assert recording.custom["scenario"] == "config/scenarios/head_on.yaml"
    assert recording.custom["avoider_parameters"] == {"deadline": 5.0, "max_future": 0.5}
    report = replay(bag)
    # How many designs 1.5 s of flight at real time holds depends on the machine's load (one run on a
    # machine loaded far past its two cores made 3 plans, 2 of them designs): every one is compared,
    # and at least two, the second warm-started from the first as every design after it is.
    assert all(c.replayed is not None for c in report.comparisons), report.comparisons
    assert report.reproduced and len(report.comparisons) >= 2, report.disagreements


@pytest.mark.parametrize("args, says", [
    (["--duration", "0"], "--duration must be in (0, 12] s (the scenario's)"),
    (["--avoider-param", "deadline"], "expected NAME=VALUE"),
    (["--record", "EXISTING"], "exists already"),
    (["--record", "NEW", "--record-exclude", "("], "not a regular expression"),
])
def test_the_demo_refuses_bad_recording_options_before_flying(tmp_path, capsys, args, says):
    (tmp_path / "EXISTING").mkdir()
    args = [str(tmp_path / a) if a in ("EXISTING", "NEW") else a for a in args]
    scenario = Path(cli.__file__).resolve().parents[2] / "config" / "scenarios" / "head_on.yaml"
    assert cli.main(["demo", str(scenario), "--out", str(tmp_path / "out"), *args]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "NEW").exists()


@pytest.mark.parametrize("file, args, says", [
    ("config/vehicle.yaml", [], "neither a scenario file (an `ego` section"),
    ("config/fleets/swap_2.yaml", ["--record", "NEW"], "--record is for one vehicle (a scenario file)"),
    ("config/scenarios/head_on.yaml", ["--runs", "2"], "--runs 2 is for a fleet file"),
    ("config/scenarios/head_on.yaml", ["--no-cooperation"], "--no-cooperation is for a fleet file"),
])
def test_the_demo_tells_a_scenario_from_a_fleet_file_and_refuses_the_other_kinds_options(tmp_path, capsys, file,
                                                                                          args, says):
    """`reach-ca demo FILE` decides by the file's contents; neither kind, or an option for the
    other kind, exits 2 before anything flies, saying what was wrong and what was expected."""
    root = Path(cli.__file__).resolve().parents[2]
    args = [str(tmp_path / a) if a == "NEW" else a for a in args]
    assert cli.main(["demo", str(root / file), "--out", str(tmp_path / "out"), *args]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "NEW").exists() and not (tmp_path / "out").exists()
