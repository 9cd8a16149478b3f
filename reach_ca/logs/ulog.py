"""PX4 ULog files (.ulg) through pyulog (an optional extra: `pip install pyulog`)."""

from __future__ import annotations

from pathlib import Path

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.identify.series import LogStreams
from reach_ca.logs.px4 import TOPICS, px4_streams

__all__ = ["read_ulog", "ulog_topics"]


def ulog_topics(data_list) -> dict:
    """{topic: {field: array}} from pyulog's data_list, instance 0 of each topic (multi_id 0: the
    primary estimator and controller)."""
    out: dict = {}
    for d in sorted(data_list, key=lambda d: d.multi_id):
        if d.name in TOPICS and d.name not in out:
            out[d.name] = dict(d.data)
    return out


def read_ulog(path) -> LogStreams:
    """The LogStreams of a .ulg file. InvalidInput when the file is not a readable ULog."""
    try:
        from pyulog import ULog
    except ImportError as exc:
        raise ModuleNotFoundError("reading .ulg files needs pyulog: pip install pyulog (or the package's 'logs' "
                                  "extra)", name="pyulog") from exc
    p = Path(path)
    try:
        ulog = ULog(str(p), list(TOPICS))
    except Exception as exc:
        raise InvalidInput(f"{p}: not a readable ULog file ({type(exc).__name__}: {exc})") from exc
    return px4_streams(ulog_topics(ulog.data_list), str(p))
