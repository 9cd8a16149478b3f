"""A fleet over real DDS: the installed `sim` with a fleet file, and one `avoider` and one `mpc`
process per vehicle in its namespace, on a reserved domain, recorded from the test process
(reach_ca.harness.flight). The two-drone head-on swap: the avoiders exchange committed
tubes through the sim's link and keep every pair apart while both reach their goals."""

from pathlib import Path

import pytest

from reach_ca.harness.flight import avoider_stats, fly_processes

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

ROOT = Path(__file__).resolve().parents[2]


def test_two_drones_swap_over_dds_exchanging_commitments(ros_domain, tmp_path, record_property):
    flight = fly_processes(ROOT / "config" / "fleets" / "swap_2.yaml", domain_id=ros_domain,
                           log_dir=tmp_path / "logs", real_time_factor=0.5)
    s = flight.log.summary()
    stats = avoider_stats(flight)
    for key in ("smallest_pair_distance_m", "time_all_arrived_s", "rules"):
        record_property(key, s[key])
    record_property("wall_time_s", round(flight.wall_time, 1))
    logs = "\n".join(f"--- {k}\n{v}" for k, v in flight.logs.items())
    assert s["smallest_pair_distance_m"] >= s["separation_m"], (s, logs)
    assert s["all_arrived"], (s["arrival_times_s"], logs)
    # The commitments went round: each avoider published its own and planned nested in them
    # against its peer's (first contact once, then nested plans).
    assert all(st["commitments_published"] > 0 for st in stats.values()), stats
    assert s["rules"].get("nested", 0) > 0 and s["rules"].get("first contact", 0) >= 2, s["rules"]
    received = [int(d[-1][2].get("commitments received", 0)) for d in flight.diagnostics.values()]
    assert all(r > 0 for r in received), received
    assert not any("link lost" in r for plans in flight.log.plans for p in plans for r in p[5]), s["rules"]
    assert all(code == 0 for code in flight.exit_codes.values()), (flight.exit_codes, logs)
