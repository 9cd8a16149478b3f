"""The fleet on ROS: naming a fleet member, and the link model the fleet's sim relays through.

A node of one vehicle of a fleet is given `scenario: FLEET_FILE#VEHICLE_ID`: the member's
one-vehicle scenario (core.fleet_scenario), so the avoider and the mpc of that vehicle configure
themselves exactly as `reach-ca fleet` does, from the same file.

`Link` is the radio between the vehicles (the fleet file's `link`): the core's delay line
(core.sim.link.DelayLine, the one the core loop flies) on a clock in seconds. What is handed to
it for a receiver comes out `latency` s later, or never with probability `loss`, each message
decided on its own. It holds messages, not their meaning: the sim puts the peers' tracks and
their committed tubes (as they arrived from the senders' avoiders) through it, on the simulated
clock. No rclpy here.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from reach_ca.core.base.errors import InvalidInput, read_as_invalid_input
from reach_ca.core.scenarios.fleet_scenario import FleetScenario, LinkSettings, load_fleet
from reach_ca.core.sim.link import DelayLine

__all__ = ["split_member", "fleet_of", "member_scenario", "member_index", "Link"]


def split_member(path: str) -> tuple[str, str]:
    """'FLEET_FILE#VEHICLE_ID' -> (FLEET_FILE, VEHICLE_ID); InvalidInput when either is empty."""
    file, sep, vid = str(path).partition("#")
    if not sep or not file or not vid:
        raise InvalidInput(f"fleet member {path!r}: expected FLEET_FILE#VEHICLE_ID, e.g. "
                           "config/fleets/swap_4.yaml#uav1")
    return file, vid


@lru_cache(maxsize=8)
def fleet_of(file: str) -> FleetScenario:
    """The fleet file, loaded once per process (every failure as InvalidInput)."""
    with read_as_invalid_input(f"fleet file {file!r}"):
        return load_fleet(file)


def member_index(path: str) -> tuple[FleetScenario, int]:
    """(the fleet, the member's index) for 'FLEET_FILE#VEHICLE_ID'."""
    file, vid = split_member(path)
    fleet = fleet_of(file)
    if vid not in fleet.ids:
        raise InvalidInput(f"fleet member {path!r}: no vehicle {vid!r} in {file} (expected one of "
                           f"{', '.join(fleet.ids)})")
    return fleet, fleet.ids.index(vid)


def member_scenario(path: str):
    """The one-vehicle Scenario of 'FLEET_FILE#VEHICLE_ID'."""
    fleet, k = member_index(path)
    return fleet.members[k].scenario


class Link(DelayLine):
    """The fleet file's link as a delay line on the caller's clock in seconds (core.sim.link):
    `send(now, receiver, item)` queues item for `receiver`, due `settings.latency` s later, lost
    with probability `settings.loss`; `due(now)` returns the (receiver, item) pairs whose time
    has come, oldest first (ties in the order sent)."""

    def __init__(self, settings: LinkSettings, rng: np.random.Generator):
        super().__init__(settings.latency, settings.loss, rng)
        self.settings = settings
