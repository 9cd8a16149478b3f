"""Flight-log readers: PX4 ULog (pyulog), ulog2csv CSV files, rosbag2 recordings of the package's
topics. Each returns core.identify's LogStreams; `read_log` tells the kind from the path."""

from __future__ import annotations

from pathlib import Path

from reach_ca.core.base.errors import InvalidInput

__all__ = ["read_log", "log_kind"]


def log_kind(path) -> str:
    """'ulog', 'csv' or 'bag' for `path` (a .ulg file; a folder or prefix of ulog2csv files; a
    rosbag2 directory or its .mcap / .db3 file). InvalidInput when it is none of them."""
    p = Path(path)
    if p.suffix == ".ulg":
        if not p.is_file():
            raise InvalidInput(f"{path}: no such file")
        return "ulog"
    if p.is_dir() and (p / "metadata.yaml").is_file() or p.suffix in (".mcap", ".db3") and p.is_file():
        return "bag"
    if p.is_dir() and any(p.glob("*.csv")) or not p.exists() and p.parent.is_dir() and any(p.parent.glob(p.name + "_*.csv")):
        return "csv"
    raise InvalidInput(f"{path}: not a flight log this package reads (expected a PX4 .ulg file, a folder or prefix "
                       "of ulog2csv CSV files, or a rosbag2 recording: a directory with metadata.yaml, or .mcap)")


def read_log(path):
    """The LogStreams of the log at `path` (see log_kind)."""
    kind = log_kind(path)
    if kind == "ulog":
        from reach_ca.logs.ulog import read_ulog
        return read_ulog(path)
    if kind == "csv":
        from reach_ca.logs.csvlog import read_csv_log
        return read_csv_log(path)
    from reach_ca.logs.bag import read_bag_log
    return read_bag_log(path)
