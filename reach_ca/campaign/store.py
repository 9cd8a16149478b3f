"""A campaign directory on disk: its manifest (campaign.json), the append-only encounters.csv that
rows stream into, the lock that keeps a second driver out, and the merge of several directories
into one set of rows (docs/campaign.md, "Resuming" and "Merging").

Layout of a campaign directory DIR:

    DIR/campaign.json    schema_version, seed, first index, encounter count, CampaignSettings, the base
                         scenario's SHA-256 and the CSV columns: what a resume must match
    DIR/encounters.csv   header, then one line per finished encounter in the order they finished,
                         each written with one write(), flushed and fsync'ed
    DIR/.lock            flock'ed by the driver that appends (released when it exits or dies)

A CSV record is always one physical line (text fields are written with newlines turned into
spaces), so a record is complete exactly when its line ends in a newline and has len(CSV_COLUMNS)
fields: a write torn by a crash can only be the last line, and it is detected and dropped.

Schema versions (SCHEMA_VERSION, SCHEMA_COLUMNS): schema 1 has no graded-alert columns, schema 2
has them, schema 3 also the air's (AIR_COLUMNS: wind and gusts), schema 4 (what this version
writes) the cost of avoiding too (COST_COLUMNS, cost_*).
campaign.json says its `schema_version`; one written before that key existed reads as schema 1
when its columns are schema 1's (and as 2 when they are schema 2's). An encounters.csv says its
schema by its header (the columns of one schema). An earlier schema's file still merges
(read_rows(..., any_schema=True)): its rows count in every statistic but those of the columns it
lacks, which stay blank. It cannot be resumed: appended rows would not fit its header.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.cost import COST_COLUMNS
from reach_ca.campaign.report import AIR_COLUMNS, CSV_COLUMNS, TIMING_COLUMNS, _fmt
from reach_ca.campaign.sampling import _base_dict, _default_base
from reach_ca.campaign.settings import CampaignSettings

MANIFEST = "campaign.json"
ROWS = "encounters.csv"
LOCK = ".lock"
# campaign.json before schema_version existed said only {"format": 1}.
_FORMAT_BEFORE_SCHEMA = 1

# Columns whose values are integers; the text columns stay strings; every other one is a float.
INT_COLUMNS = frozenset(
    ["index", "seed", "flight_seed", "n_intruders", "nominal_violation", "mitigated_violation", "ended_early",
     "plans", "plans_ok", "plans_warn", "plans_error", "unsafe_plans", "declared_unsafe_in_advance", "fallbacks",
     "previous_tubes", "all_plans_safe", "plans_over_0_2s", "preventive_raises", "corrective_raises",
     "warning_raises", "nominal_preventive_raises", "nominal_corrective_raises", "nominal_warning_raises",
     "cost_in_time"])
TEXT_COLUMNS = frozenset(
    [c for c in CSV_COLUMNS if c.startswith("kind_")]
    + ["relative_speeds", "start_distances", "nominal_closest_intruder", "mitigated_closest_intruder",
       "first_unsafe_message", "worst_message", "error", "loss_intruder", "max_alert", "nominal_loss_intruder",
       "nominal_max_alert"])
# What identifies an encounter's result: every column but the measured wall times.
OUTCOME_COLUMNS = tuple(c for c in CSV_COLUMNS if c not in TIMING_COLUMNS)
# The graded alerts' columns: schema 2 added them (see the module docstring).
ALERT_COLUMNS = tuple(c for c in CSV_COLUMNS if c.removeprefix("nominal_") in (
    "loss_time", "loss_intruder", "max_alert", "preventive_lead_s", "corrective_lead_s", "warning_lead_s",
    "preventive_raises", "corrective_raises", "warning_raises")) + ("shadow_time_s",)
SCHEMA_VERSION = 4
_NEWER = {1: set(ALERT_COLUMNS) | set(AIR_COLUMNS) | set(COST_COLUMNS), 2: set(AIR_COLUMNS) | set(COST_COLUMNS),
          3: set(COST_COLUMNS)}
SCHEMA_COLUMNS = {**{v: tuple(c for c in CSV_COLUMNS if c not in cols) for v, cols in _NEWER.items()}, 4: tuple(CSV_COLUMNS)}
# What each earlier schema lacks, for the notes of a merge.
SCHEMA_LACKS = {1: "no alert, air or cost columns", 2: "no air or cost columns", 3: "no cost columns"}


def schema_of(columns) -> int | None:
    """The schema version whose CSV columns are `columns` (in order), or None."""
    return next((v for v, cols in SCHEMA_COLUMNS.items() if list(columns) == list(cols)), None)


def base_sha256(base: str) -> str:
    """SHA-256 (hex) of the base scenario file `base` ('' = the default one): part of what a
    resume and a merge must agree on, since every flight reads it."""
    path = Path(base) if base else _default_base()
    _base_dict(base)                                   # the same errors as a run for an unreadable file
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass
class Manifest:
    """What campaign.json holds: the campaign's identity (the rows of encounters first..first+n-1
    of `seed` flown with `settings`) and, informative only, the sessions that appended to it."""

    seed: int
    first: int
    encounters: int
    settings: CampaignSettings
    base_sha256: str
    columns: list = field(default_factory=lambda: list(CSV_COLUMNS))
    sessions: list = field(default_factory=list)
    schema_version: int = SCHEMA_VERSION

    def indices(self) -> range:
        return range(self.first, self.first + self.encounters)

    def to_json(self) -> dict:
        return {"schema_version": self.schema_version, "seed": self.seed, "first": self.first, "encounters": self.encounters,
                "settings": asdict(self.settings), "base_sha256": self.base_sha256, "columns": self.columns,
                "sessions": self.sessions}

    @classmethod
    def from_json(cls, data: dict, where: Path) -> "Manifest":
        if not isinstance(data, dict):
            raise InvalidInput(f"{where}: expected a campaign manifest (a JSON object), got {type(data).__name__}")
        try:
            known = {f.name for f in fields(CampaignSettings)}
            unknown = set(data["settings"]) - known
            if unknown:
                raise InvalidInput(f"{where}: unknown settings {sorted(unknown)} (this version knows {sorted(known)})")
            return cls(seed=int(data["seed"]), first=int(data["first"]), encounters=int(data["encounters"]),
                       settings=CampaignSettings(**data["settings"]), base_sha256=str(data["base_sha256"]),
                       columns=list(data["columns"]), sessions=list(data.get("sessions", [])),
                       schema_version=_manifest_schema(data, where))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"{where}: malformed campaign manifest ({type(exc).__name__}: {exc})") from exc

    def differences(self, other: "Manifest", labels: tuple[str, str] = ("stored", "given"),
                    skip: tuple[str, ...] = ()) -> list[str]:
        """What differs between two campaigns' identities, one 'name: labels[0] X, labels[1] Y'
        each (the names in `skip` not compared)."""
        mine = {"schema_version": self.schema_version, "seed": self.seed, "first": self.first,
                "encounters": self.encounters, "base_sha256": self.base_sha256, "columns": len(self.columns)}
        theirs = {"schema_version": other.schema_version, "seed": other.seed, "first": other.first,
                  "encounters": other.encounters, "base_sha256": other.base_sha256, "columns": len(other.columns)}
        if self.columns != other.columns:
            mine["columns"], theirs["columns"] = "other CSV columns", "these CSV columns"
        mine.update({f"settings.{k}": v for k, v in asdict(self.settings).items()})
        theirs.update({f"settings.{k}": v for k, v in asdict(other.settings).items()})
        return [f"{k}: {labels[0]} {mine[k]!r}, {labels[1]} {theirs[k]!r}" for k in mine
                if k not in skip and mine[k] != theirs[k]]


def _manifest_schema(data: dict, where: Path) -> int:
    """The schema version of a manifest's JSON: its `schema_version`, or for one written before
    that key (`format` 1) the schema of its columns, schema 1 when they are none of them."""
    if "schema_version" in data:
        version = data["schema_version"]
        if version not in SCHEMA_COLUMNS:
            raise InvalidInput(f"{where}: campaign schema_version {version!r}; this version reads schemas "
                               f"{sorted(SCHEMA_COLUMNS)}")
        return int(version)
    if data.get("format") != _FORMAT_BEFORE_SCHEMA:
        raise InvalidInput(f"{where}: expected a campaign manifest with a schema_version (or an earlier one of "
                           f"format {_FORMAT_BEFORE_SCHEMA}), got format {data.get('format')!r}")
    return schema_of(data["columns"]) or 1


def read_manifest(directory: Path) -> Manifest:
    path = Path(directory) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InvalidInput(f"{directory}: not a campaign directory (no {MANIFEST}; it is written when a "
                           f"campaign starts)") from exc
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"{path}: cannot read it ({exc})") from exc
    return Manifest.from_json(data, path)


def write_manifest(directory: Path, manifest: Manifest) -> None:
    """Write campaign.json atomically (a temporary file, fsync'ed, renamed over the old one)."""
    path = Path(directory) / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(manifest.to_json(), fh, indent=2)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# ------------------------------------------------------------------------ rows

def _one_line(v) -> str:
    s = str(_fmt(v))
    return s.replace("\r\n", " ").replace("\n", " ").replace("\r", " ")


def format_row(row: dict) -> str:
    """The CSV line (with its newline) of a row dict (CSV_COLUMNS keys; missing ones blank)."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_one_line(row.get(k, "")) for k in CSV_COLUMNS])
    return buf.getvalue()


def parse_value(column: str, text: str):
    """A CSV cell back as the flight gave it: int for INT_COLUMNS, str for TEXT_COLUMNS, float
    otherwise; '' (blank: absent intruder, no unsafe plan, a raised encounter) stays ''."""
    if column in TEXT_COLUMNS or text == "":
        return text
    return int(text) if column in INT_COLUMNS else float(text)


@dataclass
class RowsFile:
    """The rows read from one encounters.csv: `rows` (typed dicts, file order), `torn` (the
    incomplete last line that was found, or None) and `good_bytes` (the length up to the last
    complete line: where appending continues)."""

    path: Path
    rows: list
    torn: str | None
    good_bytes: int
    schema_version: int = SCHEMA_VERSION    # from the header; below 2 the ALERT_COLUMNS, below 3 the AIR_COLUMNS are blank


def read_rows(path: Path, any_schema: bool = False) -> RowsFile:
    """Read an encounters.csv written by the campaign (or by write_csv). A last line without its
    newline, or with the wrong number of fields, is a torn write: reported in `torn`, not
    returned. A damaged line before the last one is an error (InvalidInput), as is a header that
    is not schema SCHEMA_VERSION's columns, or with `any_schema` (merging, never appending) not
    the columns of any schema in SCHEMA_COLUMNS; an earlier schema's rows come back with the
    columns it lacks blank."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InvalidInput(f"{path}: cannot read it ({exc.strerror or exc})") from exc
    lines = data.split(b"\n")
    tail = lines.pop()                                  # b"" when the file ends in a newline
    complete = lines
    torn = tail.decode("utf-8", "replace") if tail else None
    if not complete:
        if torn is not None:
            raise InvalidInput(f"{path}: expected the campaign CSV header {CSV_COLUMNS[0]},...; found only a "
                               f"partial line")
        return RowsFile(path, [], None, 0)
    header = next(csv.reader([complete[0].decode("utf-8")]))
    schema = schema_of(header)
    if schema != SCHEMA_VERSION and not (any_schema and schema is not None):
        missing = [c for c in CSV_COLUMNS if c not in header]
        merge = (f"; a file of schema {schema} merges with --from-csv, but cannot be resumed"
                 if schema is not None else "")
        raise InvalidInput(f"{path}: expected a campaign CSV of schema {SCHEMA_VERSION} ({len(CSV_COLUMNS)} "
                           f"columns; missing {missing[:5]}, {len(header)} columns found){merge}")
    columns = SCHEMA_COLUMNS[schema]
    rows = []
    good = len(complete[0]) + 1
    for k, raw in enumerate(complete[1:], start=2):
        cells = _cells(raw, columns)
        if cells is None:
            if k == len(complete) and torn is None:
                # The last line has its newline but not all fields: a torn write too (NUL-filled tail).
                torn = raw.decode("utf-8", "replace")
                break
            raise InvalidInput(f"{path}: line {k} is damaged (expected {len(columns)} fields); only the last "
                               f"line can be a torn write, so this file was changed by something else")
        row = {c: parse_value(c, v) for c, v in zip(columns, cells)}
        rows.append({c: row.get(c, "") for c in CSV_COLUMNS})          # an earlier schema's alerts: blank
        good += len(raw) + 1
    return RowsFile(path, rows, torn, good, schema)


def _cells(raw: bytes, columns=CSV_COLUMNS) -> list | None:
    if b"\x00" in raw:
        return None
    try:
        cells = next(csv.reader([raw.decode("utf-8")]), [])
    except (UnicodeDecodeError, csv.Error):
        return None
    if len(cells) != len(columns):
        return None
    try:
        int(cells[0])
        for c, v in zip(columns, cells):
            parse_value(c, v)
    except ValueError:
        return None
    return cells


class RowWriter:
    """Appends rows to DIR/encounters.csv, each once: a row whose index is already in the file
    (or was written by this writer) is not written again (`write` returns False). Every row is
    one write() of one line, flushed and fsync'ed before `write` returns."""

    def __init__(self, path: Path, good_bytes: int, present: set[int]):
        self.path = Path(path)
        self.present = set(present)
        new = not self.path.exists() or good_bytes == 0
        self.fh = open(self.path, "r+b" if not new else "wb")
        self.fh.truncate(good_bytes)                   # drops a torn last line
        self.fh.seek(good_bytes)
        if new:
            self._append(format_row(dict(zip(CSV_COLUMNS, CSV_COLUMNS))))

    def _append(self, line: str) -> None:
        self.fh.write(line.encode("utf-8"))
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def write(self, row: dict) -> bool:
        i = int(row["index"])
        if i in self.present:
            return False
        self._append(format_row(row))
        self.present.add(i)
        return True

    def close(self) -> None:
        self.fh.close()


class DirectoryLock:
    """An exclusive flock on DIR/.lock for as long as a driver appends to DIR; a second driver on
    the same directory gets InvalidInput naming the holder. The kernel releases it when the
    process exits, however it exits."""

    def __init__(self, directory: Path):
        import fcntl
        self.path = Path(directory) / LOCK
        self.fh = open(self.path, "a+", encoding="utf-8")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self.fh.seek(0)
            holder = self.fh.read().strip() or "another process"
            self.fh.close()
            raise InvalidInput(f"{directory}: another campaign driver is writing to it ({holder}); wait for it "
                               f"or stop it, then --resume") from exc
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"pid {os.getpid()}\n")
        self.fh.flush()

    def release(self) -> None:
        self.fh.close()


# ------------------------------------------------------------------------ merging

def same_outcome(a: dict, b: dict) -> list[str]:
    """The OUTCOME_COLUMNS in which two rows of the same encounter differ (as written)."""
    return [c for c in OUTCOME_COLUMNS if _one_line(a.get(c, "")) != _one_line(b.get(c, ""))]


def merge_rows(sources: list[tuple[str, list[dict]]]) -> tuple[list[dict], int]:
    """One row per (seed, index) from several named row lists: identical duplicates (the same
    OUTCOME_COLUMNS; the wall times may differ) count once, the first one kept; a duplicate with a
    different outcome is an InvalidInput naming both sources and the columns. Returns the rows
    sorted by (seed, index) and the number of duplicates dropped."""
    seen: dict[tuple[int, int], tuple[str, dict]] = {}
    dropped = 0
    for name, rows in sources:
        for r in rows:
            key = (int(r["seed"]), int(r["index"]))
            if key in seen:
                other, prev = seen[key]
                diff = same_outcome(prev, r)
                if diff:
                    raise InvalidInput(f"encounter {key[1]} of seed {key[0]} is in {other} and in {name} with "
                                       f"different results (columns {diff[:6]}); the same encounter must give the "
                                       f"same row, so these were flown with different code or settings")
                dropped += 1
                continue
            seen[key] = (name, r)
    return [r for _, r in sorted(((k, v[1]) for k, v in seen.items()), key=lambda kv: kv[0])], dropped
