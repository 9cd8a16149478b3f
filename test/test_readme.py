"""The README's Python API example runs as written and says what it claims."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_python_api_example_runs(monkeypatch):
    text = README.read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(README.parent)
    env: dict = {}
    exec(compile(code, "README.md (Python API)", "exec"), env)
    report = env["report"]
    assert report.status == "safe" and report.verified_margin >= 0 > report.margin_before
    assert env["tube"].set_at(5.0, env["model"].C[:2]).outline_2d().shape == (96, 2)
