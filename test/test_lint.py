"""Lint is part of the suite: ruff with the repository's ruff.toml over the package, the tests,
the benchmarks and the tools. A finding fails this test with ruff's own lines."""

from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    run = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "reach_ca", "test", "bench", "tools"],
                         cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, f"ruff check failed:\n{run.stdout}{run.stderr}"
