"""The radio between the vehicles of a fleet, without ROS: a delay line with loss, and the peer
track a vehicle's state becomes on it.

`DelayLine` holds messages, not their meaning: what is handed to it for a receiver comes out
`latency` later, or never with probability `loss`, each message decided on its own, on the
caller's clock and random generator (a seeded run repeats). The clock's unit is the caller's:
the core loop counts physics ticks (core.sim.loop), the fleet's sim node seconds
(interface.fleet_link.Link). The same line carries a vehicle's own delayed sensor tracks in the
core loop (FlightSettings.drop and track_delay).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from reach_ca.core.scenarios.fleet_scenario import LinkSettings
from reach_ca.core.tubes.tracks import Track

__all__ = ["DelayLine", "peer_track"]


class DelayLine:
    """A delay line with loss. `send(now, receiver, item)` queues item for `receiver` (lost with
    probability `loss`: one uniform draw per message, drawn before anything else about it);
    `due(now)` returns the (receiver, item) pairs whose time has come, oldest first (ties in the
    order sent). `passes()` and `put` are the two halves of `send`, for a sender that draws the
    loss before it builds the message (the core loop's peer tracks: a lost track draws no
    noise). Counters: sent, lost, delivered."""

    def __init__(self, latency: float, loss: float, rng: np.random.Generator):
        self.latency = latency
        self.loss = float(loss)
        self.rng = rng
        self._queue: list = []
        self._order = itertools.count()
        self.sent = 0
        self.lost = 0
        self.delivered = 0

    def passes(self) -> bool:
        """Whether the next message gets through (one uniform draw); counts it as sent."""
        self.sent += 1
        if self.rng.uniform() < self.loss:
            self.lost += 1
            return False
        return True

    def put(self, now: float, receiver, item) -> None:
        """Queue `item` for `receiver`, due at now + latency (its loss already decided)."""
        heapq.heappush(self._queue, (now + self.latency, next(self._order), receiver, item))

    def send(self, now: float, receiver, item) -> bool:
        """Queue `item` for `receiver`; returns False when the line lost it."""
        if not self.passes():
            return False
        self.put(now, receiver, item)
        return True

    def due(self, now: float) -> list:
        """The (receiver, item) pairs due at `now` or before, oldest first; removed from the line."""
        out = []
        # 1 ns: a message due at exactly this step's time is delivered on this step (on a clock in
        # seconds; on integer ticks the tolerance changes nothing).
        while self._queue and self._queue[0][0] <= now + 1e-9:
            _, _, receiver, item = heapq.heappop(self._queue)
            out.append((receiver, item))
        self.delivered += len(out)
        return out

    def __len__(self) -> int:
        return len(self._queue)


def peer_track(vehicle_id: str, stamp: float, position, velocity, link: LinkSettings,
               rng: np.random.Generator) -> Track:
    """The track a peer receives of vehicle `vehicle_id`: its true position (3,) m and velocity
    (3,) m/s plus the link's noise (position draws first, then velocity), stamped `stamp` (s),
    with the link's covariance and a constant-velocity model of the link's acceleration sigma."""
    cov = np.diag([link.position_noise**2] * 3 + [link.velocity_noise**2] * 3)
    return Track(vehicle_id, stamp, np.asarray(position) + rng.normal(size=3) * link.position_noise,
                 np.asarray(velocity) + rng.normal(size=3) * link.velocity_noise, cov, "constant_velocity",
                 link.accel_sigma, 1.0)
