"""The falsification directory: falsify.json (what the search is), evaluations.csv (one line per
evaluation, appended and fsync'ed as each finishes, with its point z at full precision, so a
stopped search replays and continues), and the campaign's own encounters.csv of the flown ones
(reach_ca.campaign.store.RowWriter: the campaign's schema, rows keyed (seed, INDEX_BASE + k), so
they merge with campaign rows)."""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.settings import CampaignSettings

MANIFEST = "falsify.json"
EVALUATIONS = "evaluations.csv"
FIELDS = ("k", "method", "stage", "generation", "feasible", "objective", "mitigated_margin", "all_plans_safe",
          "declared", "violation", "log_weight", "error")


_AS_SHIPPED = {"separation": 1.0, "prediction": 1.0}      # no weakening (weaken.py)


@dataclass
class FalsifyManifest:
    """The search's identity (everything a resume must agree on) and its sessions."""

    method: str
    budget: int
    seed: int
    estimate: bool
    method_settings: dict
    settings: CampaignSettings
    base_sha256: str
    dim: int
    space: list = field(default_factory=list)
    absent: dict = field(default_factory=dict)
    weakening: dict = field(default_factory=lambda: dict(_AS_SHIPPED))
    stop_at_loss: bool = False
    sessions: list = field(default_factory=list)

    def identity(self) -> dict:
        return {"method": self.method, "budget": self.budget, "seed": self.seed, "estimate": self.estimate,
                "method_settings": self.method_settings, "settings": asdict(self.settings),
                "base_sha256": self.base_sha256, "dim": self.dim, "weakening": self.weakening,
                "stop_at_loss": self.stop_at_loss}

    def to_json(self) -> dict:
        return {"kind": "falsify", **self.identity(), "space": self.space, "absent": self.absent,
                "sessions": self.sessions}

    @classmethod
    def read(cls, directory: Path) -> "FalsifyManifest":
        path = Path(directory) / MANIFEST
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            return cls(d["method"], int(d["budget"]), int(d["seed"]), bool(d["estimate"]), dict(d["method_settings"]),
                       CampaignSettings(**d["settings"]), str(d["base_sha256"]), int(d["dim"]), list(d["space"]),
                       dict(d["absent"]), dict(d.get("weakening", _AS_SHIPPED)), bool(d.get("stop_at_loss", False)),
                       list(d["sessions"]))
        except FileNotFoundError as exc:
            raise InvalidInput(f"--resume {directory}: not a falsification directory (no {MANIFEST})") from exc
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InvalidInput(f"{path}: malformed falsification manifest ({type(exc).__name__}: {exc})") from exc

    def write(self, directory: Path) -> None:
        path = Path(directory) / MANIFEST
        tmp = path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(self.to_json(), fh, indent=2)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    def differences(self, other: "FalsifyManifest") -> list[str]:
        a, b = self.identity(), other.identity()
        return [f"{k}: stored {a[k]!r}, given {b[k]!r}" for k in a if a[k] != b[k]]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v).replace("\n", " ").replace("\r", " ")


class EvaluationLog:
    """evaluations.csv: read what is there (a torn last line is dropped), append each record as
    one fsync'ed line."""

    def __init__(self, directory: Path, dim: int, resume: bool):
        self.path = Path(directory) / EVALUATIONS
        self.columns = list(FIELDS) + [f"z_{i}" for i in range(dim)]
        self.records: dict[int, dict] = {}
        good = 0
        if resume and self.path.exists():
            good = self._read()
        self.fh = open(self.path, "r+b" if good else "wb")
        self.fh.truncate(good)
        self.fh.seek(good)
        if not good:
            self._append(self.columns)

    def _read(self) -> int:
        self.records, good = parse_log(self.path, self.columns)
        return good

    def _append(self, cells: list) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_cell(c) for c in cells])
        self.fh.write(buf.getvalue().encode("utf-8"))
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def add(self, rec: dict) -> None:
        if rec["k"] in self.records:
            return
        self._append([rec.get(c) for c in FIELDS] + list(rec["z"]))
        self.records[rec["k"]] = rec

    def close(self) -> None:
        self.fh.close()


def _typed(rec: dict) -> dict:
    out = {"k": int(rec["k"]), "method": rec["method"], "stage": rec["stage"], "generation": int(rec["generation"]),
           "feasible": int(rec["feasible"]), "error": rec["error"]}
    for c in ("objective", "mitigated_margin", "log_weight"):
        out[c] = float(rec[c]) if rec[c] != "" else None
    for c in ("all_plans_safe", "declared", "violation"):
        out[c] = int(rec[c]) if rec[c] != "" else None
    out["z"] = tuple(float(v) for k, v in rec.items() if k.startswith("z_"))
    return out


def parse_log(path: Path, columns: list) -> tuple[dict, int]:
    """The records of an evaluations.csv by k, and the bytes up to its last complete line (a
    torn last line is left out; a damaged line before it is an error)."""
    lines = Path(path).read_bytes().split(b"\n")
    lines.pop()                                         # b"" after a final newline, else a torn line
    if not lines:
        return {}, 0
    header = next(csv.reader([lines[0].decode()]))
    if header != columns:
        raise InvalidInput(f"{path}: expected the columns {columns[:4]}... of a {len(columns)}-column log, found "
                           f"{len(header)} columns")
    records, good = {}, len(lines[0]) + 1
    for n, raw in enumerate(lines[1:], start=2):
        cells = next(csv.reader([raw.decode("utf-8", "replace")]), [])
        if len(cells) != len(columns):
            if n == len(lines):
                break                                   # a torn last line: flown again
            raise InvalidInput(f"{path}: line {n} is damaged (expected {len(columns)} fields)")
        rec = _typed(dict(zip(columns, cells)))
        records[rec["k"]] = rec
        good += len(raw) + 1
    return records, good


def read_records(directory: Path, dim: int) -> dict:
    """The evaluation records of a search directory (read only)."""
    path = Path(directory) / EVALUATIONS
    return parse_log(path, list(FIELDS) + [f"z_{i}" for i in range(dim)])[0] if path.exists() else {}
