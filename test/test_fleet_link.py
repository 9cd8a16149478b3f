"""The fleet's link model and member names (reach_ca.interface.fleet_link): no ROS needed."""

import numpy as np
import pytest

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.fleet_scenario import LinkSettings
from reach_ca.interface.fleet_link import Link, member_index, member_scenario, split_member


def test_the_link_delivers_after_its_latency_in_order():
    link = Link(LinkSettings(latency=0.1, loss=0.0), np.random.default_rng(0))
    link.send(1.0, "a", 1)
    link.send(1.0, "b", 2)
    link.send(1.05, "a", 3)
    assert link.due(1.09) == []
    assert link.due(1.1) == [("a", 1), ("b", 2)]
    assert link.due(1.2) == [("a", 3)] and len(link) == 0


def test_the_link_loses_the_fraction_it_is_told_to():
    link = Link(LinkSettings(latency=0.0, loss=0.3), np.random.default_rng(1))
    kept = sum(link.send(0.0, "a", i) for i in range(4000))
    assert kept == len(link.due(0.0)) and abs(kept / 4000 - 0.7) < 0.03
    assert link.lost + kept == link.sent == 4000


def test_a_member_is_named_file_hash_id():
    fleet, k = member_index("config/fleets/swap_4.yaml#uav3")
    assert fleet.ids[k] == "uav3"
    sc = member_scenario("config/fleets/swap_4.yaml#uav3")
    assert np.allclose(sc.goal, fleet.members[k].scenario.goal)
    assert split_member("a.yaml#x") == ("a.yaml", "x")
    with pytest.raises(InvalidInput, match="expected one of uav1, uav2, uav3, uav4"):
        member_index("config/fleets/swap_4.yaml#uav9")
    with pytest.raises(InvalidInput, match="expected FLEET_FILE#VEHICLE_ID"):
        split_member("config/fleets/swap_4.yaml#")
