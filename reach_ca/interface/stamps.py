"""Times on the wire: builtin_interfaces Time and Duration <-> float seconds (1 ns quantised).

Times are float seconds on the ROS clock in the core; messages carry them as integer (sec,
nanosec), so any time that crosses a message is quantised to 1 ns.
"""

from __future__ import annotations

import math

from builtin_interfaces.msg import Duration, Time

from reach_ca.core.base.errors import InvalidInput

__all__ = ["stamp_to_seconds", "seconds_to_stamp", "duration_to_seconds", "seconds_to_duration", "NS"]

NS = 1_000_000_000

def _split_ns(t: float, name: str, allow_negative: bool) -> tuple[int, int]:
    """Float seconds -> (sec, nanosec) with 0 <= nanosec < 1e9, rounded to the nearest ns."""
    t = float(t)
    if not math.isfinite(t) or (t < 0 and not allow_negative):
        bound = "finite" if allow_negative else "finite and >= 0"
        raise InvalidInput(f"{name}: expected a time in seconds, {bound}, got {t!r}")
    sec = math.floor(t)
    nsec = round((t - sec) * NS)  # t - floor(t) is exact in floating point
    if nsec >= NS:
        sec, nsec = sec + 1, nsec - NS
    if not -2**31 <= sec < 2**31:
        raise InvalidInput(f"{name}: {t!r} s does not fit a ROS time (int32 seconds)")
    return int(sec), int(nsec)


def stamp_to_seconds(stamp: Time) -> float:
    """builtin_interfaces/Time -> float seconds (sec + nanosec / 1e9)."""
    return stamp.sec + stamp.nanosec / NS


def seconds_to_stamp(t: float) -> Time:
    """Float seconds (finite, >= 0) -> builtin_interfaces/Time, rounded to the nearest ns."""
    sec, nsec = _split_ns(t, "stamp", allow_negative=False)
    return Time(sec=sec, nanosec=nsec)


def duration_to_seconds(d: Duration) -> float:
    """builtin_interfaces/Duration -> float seconds."""
    return d.sec + d.nanosec / NS


def seconds_to_duration(t: float) -> Duration:
    """Float seconds (finite, may be negative) -> builtin_interfaces/Duration, nearest ns."""
    sec, nsec = _split_ns(t, "duration", allow_negative=True)
    return Duration(sec=sec, nanosec=nsec)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)
