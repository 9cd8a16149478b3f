"""The Monte Carlo campaign (reach_ca/campaign/): sampler, geometry, statistics, end to end."""

import csv
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.stats import binomtest, norm

from reach_ca import campaign as cm
from reach_ca.core.online.alerts import ALERT_LEVELS
from reach_ca.core.sim.closed_loop import FlightSettings, fly

R = cm.RANGES


@pytest.fixture(autouse=True)
def paper_base(monkeypatch):
    """These tests check the paper's distribution (its base, config/scenarios/head_on.yaml);
    test_campaign_realistic.py checks the realistic one, the default base."""
    monkeypatch.setattr(cm.sampling, "DEFAULT_BASE", "head_on.yaml")
    monkeypatch.setattr(cm.sampling, "_DISTRIBUTIONS", {})


# ------------------------------------------------------------------------ the sampler

@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), index=st.integers(0, 10**6))
def test_sampler_respects_the_documented_distribution(seed, index):
    spec = cm.sample_encounter(seed, index)
    assert R["ego_speed"][0] <= spec.ego_speed <= R["ego_speed"][1]
    assert R["position_noise"][0] <= spec.position_noise <= R["position_noise"][1]
    assert R["velocity_noise"][0] <= spec.velocity_noise <= R["velocity_noise"][1]
    assert 1 <= len(spec.intruders) <= 3
    s = cm.CampaignSettings()
    for it in spec.intruders:
        assert it.kind in cm.KINDS
        assert R["speed"][0] <= it.speed <= R["speed"][1]
        assert s.cpa_min <= it.cpa_time <= s.cpa_max
        assert 0.0 <= it.miss <= R["miss_fraction"][1] * 1.0
        assert 0.0 <= it.miss_angle <= 360.0
        assert -180.0 < it.course <= 180.0
        c = abs(it.course)
        if it.kind == "head_on":
            assert R["head_on_course"][0] - 1e-9 <= c <= 180.0 and it.climb == 0.0
        elif it.kind == "crossing":
            assert R["crossing_course"][0] <= c <= R["crossing_course"][1] and it.climb == 0.0
        elif it.kind == "overtaking":
            assert c <= R["overtaking_course"][1] and it.climb == 0.0
            assert abs(it.speed - spec.ego_speed) >= R["overtaking_speed_difference"]
        else:
            assert R["vertical_climb"][0] <= abs(it.climb) <= R["vertical_climb"][1]
        # Start-range rule, here against the straight ego path (no path given).
        path = cm.sampling._EgoPath.straight(spec.ego_speed, s.cpa_max + 1.0)
        assert path.start_distance(it) >= R["start_range_separations"]


def test_sampler_is_reproducible_and_independent_of_order():
    a = [cm.sample_encounter(7, i) for i in range(20)]
    b = [cm.sample_encounter(7, i) for i in reversed(range(20))][::-1]
    assert a == b
    assert cm.sample_encounter(7, 3) != cm.sample_encounter(8, 3)


def test_sampler_mixture_proportions():
    specs = [cm.sample_encounter(1, i) for i in range(2000)]
    counts = np.bincount([len(s.intruders) for s in specs], minlength=4)[1:] / len(specs)
    assert np.allclose(counts, cm.COUNT_PROBS, atol=0.04)
    kinds = [it.kind for s in specs for it in s.intruders]
    # The start-range rule redraws within the class, so the class mix is as documented.
    for k, p in zip(cm.KINDS, cm.KIND_PROBS):
        assert abs(kinds.count(k) / len(kinds) - p) < 0.03, k
    # Nominal conflicts (miss < separation) in most encounters: at least one in well over half.
    conflict = np.mean([any(it.miss < 1.0 for it in s.intruders) for s in specs])
    assert conflict > 0.7


# ------------------------------------------------------------------------ geometry

@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 10**6), speed=st.floats(0.1, 0.3))
def test_placement_puts_the_closest_approach_at_the_drawn_time_and_miss(seed, speed):
    spec = cm.sample_encounter(seed, 0)
    times = np.linspace(0.0, 12.0, 4801)
    ego = np.outer(times, [speed, 0.0, 0.0])        # a straight ego path
    placed = cm.place_intruders(spec, times, ego)
    for it, p in zip(spec.intruders, placed):
        traj = np.asarray(p["position"]) + np.outer(times, p["velocity"])
        d, k = cm.segment_min_distance(traj - ego)
        assert d == pytest.approx(it.miss, abs=1e-6)
        # Constant relative velocity: the closest time is exactly cpa_time.
        rel_v = np.asarray(p["velocity"]) - [speed, 0.0, 0.0]
        rel_0 = np.asarray(p["position"])
        t_star = -rel_0 @ rel_v / (rel_v @ rel_v)
        assert t_star == pytest.approx(it.cpa_time, abs=1e-6)
        assert np.linalg.norm(p["velocity"]) == pytest.approx(it.speed)


def test_segment_min_distance_against_dense_sampling():
    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = rng.normal(size=(6, 3))
        d, _ = cm.segment_min_distance(pts)
        s = np.linspace(0, 1, 20001)[:, None]
        dense = np.concatenate([a + s * (b - a) for a, b in zip(pts[:-1], pts[1:])])
        assert d == pytest.approx(np.linalg.norm(dense, axis=1).min(), abs=1e-7)
        assert d <= np.linalg.norm(pts, axis=1).min() + 1e-15


def test_nominal_shortcut_equals_a_nominal_flight_of_the_final_scenario():
    """The campaign flies the nominal ego once (intruders placed afterwards); that must be the
    same as fly(avoid=False) on the final scenario, which is what 'flown nominal' means."""
    s = cm.CampaignSettings()
    base = cm.sampling._base_dict("")
    spec = cm.sample_encounter(0, 1)
    duration = 4.0
    assert spec.ego_speed == cm.sample_encounter(0, 1, ego_path=(np.arange(3) * 2.0, np.zeros((3, 3)))).ego_speed
    fs = FlightSettings(duration=duration, physics_dt=s.physics_dt, rate=s.rate, seed=spec.flight_seed, avoid=False)
    probe = fly(cm.scenario_for(spec, cm.sampling._placeholders(len(spec.intruders)), *base, duration, s), fs)
    placed = cm.place_intruders(spec, probe.times, probe.ego)
    intr = cm.flight._nominal_intruders(placed, probe.times, s.physics_dt)
    real = fly(cm.scenario_for(spec, placed, *base, duration, s), fs)
    assert np.array_equal(real.ego, probe.ego)
    assert np.allclose(real.intruders, intr, atol=1e-12)


# ------------------------------------------------------------------------ statistics

def test_katz_risk_ratio_by_hand():
    r = cm.risk_ratio_katz(10, 100, 40, 100)
    se = math.sqrt(1 / 10 - 1 / 100 + 1 / 40 - 1 / 100)
    z = norm.ppf(0.975)
    assert r["ratio"] == pytest.approx(0.25)
    assert r["low"] == pytest.approx(0.25 * math.exp(-z * se))
    assert r["high"] == pytest.approx(0.25 * math.exp(z * se))
    assert r["low"] == pytest.approx(0.13248, abs=1e-4) and r["high"] == pytest.approx(0.47179, abs=1e-4)
    assert not r["corrected"]


def test_katz_with_zero_mitigated_violations_uses_haldane_correction():
    r = cm.risk_ratio_katz(0, 200, 120, 200)
    rr = (0.5 / 201) / (120.5 / 201)
    se = math.sqrt(1 / 0.5 - 1 / 201 + 1 / 120.5 - 1 / 201)
    z = norm.ppf(0.975)
    assert r["ratio"] == 0.0 and r["corrected"]
    assert r["corrected_ratio"] == pytest.approx(rr)
    assert r["low"] == pytest.approx(rr * math.exp(-z * se))
    assert r["high"] == pytest.approx(rr * math.exp(z * se))
    assert cm.risk_ratio_katz(0, 10, 0, 10)["low"] is None


@pytest.mark.parametrize("k,n", [(0, 1), (0, 30), (0, 3000), (1, 50), (7, 40), (40, 40), (13, 1000)])
def test_clopper_pearson_against_scipy(k, n):
    lo, hi = cm.clopper_pearson(k, n)
    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)
    up = binomtest(k, n, alternative="less").proportion_ci(0.95, method="exact").high
    assert cm.clopper_pearson_upper(k, n) == pytest.approx(up, rel=1e-9)
    if k == 0:
        assert cm.clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    assert cm.clopper_pearson_upper(0, 3000) < 1e-3  # the 1e-3 target is reachable at n = 3000


def test_paired_bootstrap_ratio():
    rng = np.random.default_rng(0)
    nom = (rng.uniform(size=400) < 0.6).astype(int)
    mit = nom * (rng.uniform(size=400) < 0.2)
    b = cm.paired_bootstrap_ratio(mit, nom, resamples=1000, seed=1)
    point = mit.sum() / nom.sum()
    assert b["low"] < point < b["high"]
    assert b == cm.paired_bootstrap_ratio(mit, nom, resamples=1000, seed=1)
    z = cm.paired_bootstrap_ratio(np.zeros(50), np.ones(50), resamples=100)
    assert z["low"] == z["high"] == 0.0 and "note" in z


# ------------------------------------------------------------------------ end to end

@pytest.mark.slow
def test_small_campaign_end_to_end(tmp_path, capsys):
    # Cheaper than the real settings (2 Hz plans, short tails) so the test stays quick; the
    # code path is the same. Flown on to the goal, so the cost columns and cost.png are made.
    s = cm.CampaignSettings(rate=2.0, refine_iterations=0, tail=2.0, extra=0.5, cpa_min=3.5, cpa_max=3.8,
                            fly_to_goal=True)
    rows, summary = cm.campaign(4, 11, 0, tmp_path, s, progress=True)       # serial, in this process
    assert "4/4" in capsys.readouterr().err                                  # not a terminal: progress lines
    assert {p.name for p in tmp_path.iterdir()} == {"campaign.json", "encounters.csv", "summary.json",
                                                    "summary.png", "cost.png", ".lock"}
    with open(tmp_path / "encounters.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 4 and list(table[0]) == cm.CSV_COLUMNS
    assert all(r["error"] == "" for r in table)
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js["flown"] == 4 and js["errors"] == 0
    for r in rows:
        assert r["nominal_violation"] == int(r["nominal_min_distance"] < 1.0)
        assert r["mitigated_violation"] == int(r["mitigated_min_distance"] < 1.0)
        assert r["plans"] == r["plans_ok"] + r["plans_warn"] + r["plans_error"]
        # The nominal minimum is close to the smallest drawn miss (the ego path is placed exactly).
        misses = [float(r[f"miss_{j}"]) for j in range(1, r["n_intruders"] + 1)]
        assert r["nominal_min_distance"] == pytest.approx(min(misses), abs=0.02)
        # The start-range rule holds against the path the ego really flew.
        assert min(float(x) for x in r["start_distances"].split(";")) >= R["start_range_separations"]
    assert js["nominal_violations"]["count"] == sum(r["nominal_violation"] for r in rows)
    for r in rows:
        # The alert columns: a loss time exactly when separation was lost, leads only with a loss.
        assert (r["loss_time"] != "") == bool(r["mitigated_violation"])
        assert r["max_alert"] in ALERT_LEVELS
        for lv in ALERT_LEVELS[1:]:
            assert r[f"{lv}_lead_s"] == "" or (r["loss_time"] != "" and 0 <= r[f"{lv}_lead_s"] <= r["loss_time"])
        assert r["warning_raises"] <= r["corrective_raises"] <= r["preventive_raises"]
        assert (r["preventive_raises"] > 0) == (r["max_alert"] != "none")
    assert js["alerts"]["encounters"] == 4 and "nuisance" in cm.format_summary(summary)
    assert (tmp_path / "summary.png").stat().st_size > 10_000
    assert "timing" in cm.format_summary(summary)
    # The summary rebuilt from the CSV alone (an interrupted run) gives the same counts.
    again = cm.resummarise(tmp_path / "encounters.csv", tmp_path / "again", s, 1)
    for key in ("nominal_violations", "mitigated_violations", "reported_safe", "declared_unsafe_in_advance", "alerts"):
        assert again[key] == js[key]
    # An extension of the same seed (--first) merges with it into the same prefix.
    rows2, _ = cm.campaign(1, 11, 0, tmp_path / "ext", s, progress=False, first=4)
    assert [r["index"] for r in rows2] == [4]
    merged = cm.resummarise([tmp_path / "encounters.csv", tmp_path / "ext" / "encounters.csv"],
                            tmp_path / "merged", s, 1)
    assert merged["flown"] == 5
    with open(tmp_path / "merged" / "encounters.csv") as fh:
        assert [int(r["index"]) for r in csv.DictReader(fh)] == [0, 1, 2, 3, 4]
    # A file of schema 1 (before the alert columns) merges: its rows count everywhere but in the
    # alerts; it cannot be read for appending.
    from reach_ca.campaign.store import ALERT_COLUMNS, SCHEMA_COLUMNS, SCHEMA_VERSION, read_rows
    assert SCHEMA_VERSION == 4 and read_rows(tmp_path / "encounters.csv").schema_version == 4
    assert json.loads((tmp_path / "campaign.json").read_text())["schema_version"] == 4
    with open(tmp_path / "ext" / "encounters.csv") as fh, open(tmp_path / "earlier.csv", "w", newline="") as out:
        w = csv.DictWriter(out, SCHEMA_COLUMNS[1], extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(csv.DictReader(fh))
    mixed = cm.resummarise([tmp_path / "encounters.csv", tmp_path / "earlier.csv"], tmp_path / "mixed", s, 1)
    assert mixed["flown"] == 5 and mixed["alerts"]["encounters"] == 4
    assert any("campaign schema 1" in n for n in mixed["notes"])
    for key in ("nominal_violations", "mitigated_violations", "reported_safe"):
        assert mixed[key] == merged[key]
    earlier = read_rows(tmp_path / "earlier.csv", any_schema=True)
    assert earlier.schema_version == 1
    assert all(v == "" for c, v in earlier.rows[0].items() if c in ALERT_COLUMNS)
    with pytest.raises(Exception, match="schema 1 merges with --from-csv, but cannot be resumed"):
        read_rows(tmp_path / "earlier.csv")
    # Its directory, asked to resume, names the range still to fly into a new one. Its manifest,
    # written before schema_version existed ({"format": 1}), reads as schema 1.
    old_dir = tmp_path / "old"
    old_dir.mkdir()
    manifest = json.loads((tmp_path / "ext" / "campaign.json").read_text())
    del manifest["schema_version"]
    manifest.update(format=1, encounters=3, columns=list(SCHEMA_COLUMNS[1]))
    (old_dir / "campaign.json").write_text(json.dumps(manifest))
    (old_dir / "encounters.csv").write_text((tmp_path / "earlier.csv").read_text())
    assert cm.read_manifest(old_dir).schema_version == 1
    with pytest.raises(Exception, match="schema 1.*--first 5 --encounters 2"):
        cm.campaign(3, 11, 0, old_dir, s, progress=False, first=4, resume=True)
    # A manifest of that format with schema 2's columns (written before the key) reads as schema 2;
    # an unknown schema is refused, naming the ones this version reads.
    manifest.update(columns=list(SCHEMA_COLUMNS[2]))
    (old_dir / "campaign.json").write_text(json.dumps(manifest))
    assert cm.read_manifest(old_dir).schema_version == 2
    manifest["schema_version"] = 5
    (old_dir / "campaign.json").write_text(json.dumps(manifest))
    with pytest.raises(Exception, match=r"schema_version 5; this version reads schemas \[1, 2, 3, 4\]"):
        cm.read_manifest(old_dir)
    # The same rows twice count once; the same encounter with another outcome is an error.
    dup = cm.resummarise([tmp_path / "encounters.csv"] * 2, tmp_path / "dup", s, 1)
    assert dup["flown"] == 4 and dup["duplicates_dropped"] == 4
    text = (tmp_path / "encounters.csv").read_text().splitlines()
    cells = next(csv.reader([text[1]]))
    cells[cm.CSV_COLUMNS.index("mitigated_min_distance")] = "9.5"
    with open(tmp_path / "changed.csv", "w", newline="") as fh:
        fh.write(text[0] + "\n")
        csv.writer(fh, lineterminator="\n").writerow(cells)
    with pytest.raises(Exception, match="different results"):
        cm.resummarise([tmp_path / "encounters.csv", tmp_path / "changed.csv"], tmp_path / "dup2", s, 1)


def test_shadow_alerts_grade_the_nominal_flight(tmp_path):
    """With shadow_alerts the avoider also plans on the nominal flight without flying its tubes:
    its alert columns measure the nominal losses of separation (which most encounters have)."""
    s = cm.CampaignSettings(rate=2.0, refine_iterations=0, tail=2.0, extra=0.5, cpa_min=3.5, cpa_max=3.8,
                            shadow_alerts=True)
    rows, summary = cm.campaign(2, 11, 0, tmp_path, s, progress=False)
    for r in rows:
        assert r["error"] == ""
        assert (r["nominal_loss_time"] != "") == bool(r["nominal_violation"])
        assert r["nominal_max_alert"] in ALERT_LEVELS
        if r["nominal_violation"]:
            # The avoider saw the conflict coming: at least preventive before the nominal loss.
            assert r["nominal_preventive_lead_s"] != "" and r["nominal_preventive_lead_s"] > 0
        for lv in ALERT_LEVELS[1:]:
            lead = r[f"nominal_{lv}_lead_s"]
            assert lead == "" or 0 <= lead <= r["nominal_loss_time"]
    shadow = summary["alerts_nominal_shadow"]
    assert shadow["encounters"] == 2 and shadow["losses"] == sum(r["nominal_violation"] for r in rows)
    assert "alerts, nominal" in cm.format_summary(summary)


def test_replay_prints_every_plan():
    import io
    s = cm.CampaignSettings(rate=2.0, refine_iterations=0, tail=1.0, extra=0.0, cpa_min=3.5, cpa_max=3.6)
    buf = io.StringIO()
    code = cm.replay(5, 0, s, stream=buf)
    text = buf.getvalue()
    assert code in (0, 1) and "mitigated min distance" in text
    assert text.count(" designed ") + text.count(" bound ") + text.count(" fallback ") >= 5


def test_cli_registers_the_command_and_rejects_bad_options(tmp_path, capsys):
    from reach_ca.commands.cli import main
    assert main(["campaign", "--encounters", "0"]) == 2
    assert main(["campaign", "--cpa-min", "5", "--cpa-max", "4", "--out", str(tmp_path)]) == 2
    assert "cpa-max" in capsys.readouterr().err
