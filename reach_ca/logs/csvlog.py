"""The CSV files pyulog's `ulog2csv` writes: one `<log>_<topic>_<instance>.csv` per topic, a header
of field names ('timestamp', 'q[0]', ...). Pass the folder (one log in it) or the common prefix
(`folder/<log>`). `write_px4_csv` writes LogStreams in the same form (the package's test logs)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.identify.series import LogStreams
from reach_ca.logs.px4 import TOPICS, px4_streams

__all__ = ["read_csv_log", "csv_files", "write_px4_csv"]

_NAME = re.compile(r"^(?P<log>.*?)_(?P<topic>" + "|".join(sorted(TOPICS, key=len, reverse=True)) + r")_(?P<inst>\d+)\.csv$")


def csv_files(path) -> tuple[str, dict]:
    """(log name, {topic: file}) for a folder holding one log's CSV files or a prefix of them."""
    p = Path(path)
    folder, prefix = (p, None) if p.is_dir() else (p.parent, p.name)
    if not folder.is_dir():
        raise InvalidInput(f"{path}: neither a folder of ulog2csv files nor a prefix of them in an existing folder")
    found: dict = {}
    for f in sorted(folder.glob("*.csv")):
        m = _NAME.match(f.name)
        if m is None or (prefix is not None and m["log"] != prefix):
            continue
        key = (m["log"], m["topic"])
        if key not in found or int(m["inst"]) < found[key][0]:
            found[key] = (int(m["inst"]), f)
    logs = sorted({log for log, _ in found})
    if not logs:
        raise InvalidInput(f"{path}: no ulog2csv files (<log>_<topic>_<instance>.csv for the topics {', '.join(TOPICS)})")
    if len(logs) > 1:
        raise InvalidInput(f"{path}: CSV files of {len(logs)} logs ({', '.join(logs[:4])}); expected one: pass the "
                           "common prefix folder/<log>")
    return logs[0], {topic: f for (_, topic), (_, f) in found.items()}


def _read(f: Path) -> dict:
    try:
        with open(f) as fh:
            header = fh.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"{f}: not a ulog2csv file ({exc})") from exc
    if data.shape[1] != len(header) or "timestamp" not in header:
        raise InvalidInput(f"{f}: {data.shape[1]} columns for {len(header)} header names, or no timestamp column; "
                           "expected ulog2csv's form")
    return {name: data[:, i] for i, name in enumerate(header)}


def read_csv_log(path) -> LogStreams:
    """The LogStreams of one log's ulog2csv files (module docstring)."""
    log, files = csv_files(path)
    return px4_streams({topic: _read(f) for topic, f in files.items()}, f"{Path(path)} ({log})")


def write_px4_csv(topics: dict, prefix) -> list[Path]:
    """Write {topic: {field: array}} as ulog2csv does (`<prefix>_<topic>_0.csv`); returns the files."""
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for topic, fields in topics.items():
        names = list(fields)
        cols = np.column_stack([np.asarray(fields[n], dtype=float) for n in names])
        path = prefix.parent / f"{prefix.name}_{topic}_0.csv"
        fmt = ["%d" if n == "timestamp" else "%.9g" for n in names]
        np.savetxt(path, cols, delimiter=",", header=",".join(names), comments="", fmt=fmt)
        out.append(path)
    return out
