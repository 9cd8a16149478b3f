"""Campaign progress on stderr: a tqdm bar (rate, ETA, the running counts in its postfix) when
stderr is a terminal, a plain line every N rows otherwise (a log file, CI), or nothing."""

from __future__ import annotations

import sys
import time

MODES = ("auto", "bar", "lines", "none")


class Counts:
    """The running counts over every row in the campaign directory (earlier sessions too)."""

    def __init__(self):
        self.rows = self.nominal = self.mitigated = self.safe = self.errors = 0

    def add(self, row: dict) -> None:
        self.rows += 1
        if row.get("error"):
            self.errors += 1
            return
        self.nominal += int(row["nominal_violation"])
        self.mitigated += int(row["mitigated_violation"])
        self.safe += int(row["all_plans_safe"])

    def postfix(self) -> dict:
        return {"nominal viol": self.nominal, "mitigated viol": self.mitigated, "reported safe": self.safe,
                "errors": self.errors}

    def text(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.postfix().items())


class Progress:
    """mode: 'bar' (tqdm), 'lines' (one line every `every` rows and at the last), 'none', or
    'auto' (bar when `stream` is a terminal, else lines). `total` rows in all, `done` of them
    already on disk when this session starts (the rate and ETA count this session's rows only)."""

    def __init__(self, total: int, done: int, mode: str = "auto", every: int = 100, stream=None,
                 counts: Counts | None = None):
        from reach_ca.core.base.errors import InvalidInput
        if mode not in MODES:
            raise InvalidInput(f"--progress: expected one of {', '.join(MODES)}, got {mode!r}")
        if every < 1:
            raise InvalidInput(f"--progress-every: expected an integer >= 1, got {every}")
        self.stream = stream or sys.stderr
        try:
            import tqdm
            have_tqdm = True
        except ImportError:
            have_tqdm = False
        if mode == "bar" and not have_tqdm:
            raise InvalidInput("--progress bar needs tqdm: pip install -e '.[campaign]' (or --progress lines)")
        if mode == "auto":
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "lines"
            if mode == "bar" and not have_tqdm:
                mode = "lines"
                self.stream.write("tqdm is not installed: progress as lines (pip install -e '.[campaign]')\n")
        self.mode, self.every, self.total, self.start = mode, every, total, done
        self.done, self.counts = done, counts or Counts()
        self.t0 = time.perf_counter()
        self.bar = None
        if mode == "bar":
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=done, file=self.stream, unit="enc", dynamic_ncols=True,
                            smoothing=0.05, desc="campaign")
            self.bar.set_postfix(self.counts.postfix(), refresh=False)

    def update(self, row: dict) -> None:
        """One row was written (`row` is already in `counts` when the caller keeps them)."""
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix(self.counts.postfix(), refresh=False)
            self.bar.update(1)
        elif self.mode == "lines" and ((self.done - self.start) % self.every == 0 or self.done == self.total):
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        new = self.done - self.start
        rate = new / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100.0 * self.done / max(self.total, 1)
        return (f"campaign {self.done}/{self.total} ({pct:.1f}%) {rate:.2f} enc/s ETA {_hms(eta)} | "
                f"{self.counts.text()}")

    def note(self, text: str) -> None:
        """A message that does not garble the bar."""
        if self.mode == "none":
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _hms(s: float) -> str:
    if s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"
