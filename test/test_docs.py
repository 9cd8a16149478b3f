"""The manual's links lead somewhere: every relative link in README.md and docs/*.md names a file
of the repository, and every #anchor a heading of its target (GitHub's heading slugs).

Pages another engineer is writing are listed in PENDING; a link to them may dangle until they land.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PENDING = {"docs/levels.md", "docs/campaign.md"}
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


def test_the_manual_has_its_pages():
    names = {p.name for p in PAGES}
    assert {"README.md", "cli.md", "scenarios.md", "ros.md", "faults.md", "benchmarks.md", "limits.md",
            "math.md"} <= names, names
    # the link pattern works: the README links every page
    linked = set(LINK.findall((ROOT / "README.md").read_text(encoding="utf-8")))
    assert {f"docs/{n}" for n in names - {"README.md"}} <= linked, sorted(linked)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    links = LINK.findall(text)
    broken = []
    for link in links:
        if re.match(r"[a-z]+:", link):
            continue                                   # http(s):, mailto:
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        rel = target.relative_to(ROOT).as_posix() if target.is_relative_to(ROOT) else str(target)
        if rel in PENDING and not target.exists():
            continue
        if not target.exists():
            broken.append(f"{link}: no file {rel}")
        elif anchor and target.suffix == ".md" and anchor not in _anchors(target):
            broken.append(f"{link}: no heading #{anchor} in {rel}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


def test_math_sections_are_numbered_and_cited_sections_exist():
    """Code, tests, config and bench cite 'docs/math.md section N'; N must be a section there."""
    math = (ROOT / "docs" / "math.md").read_text(encoding="utf-8")
    numbers = [int(n) for n in re.findall(r"^## (\d+)\. ", math, re.M)]
    assert numbers == list(range(1, len(numbers) + 1)) and numbers, numbers
    cited = set()
    for path in [*ROOT.glob("reach_ca/**/*.py"), *ROOT.glob("test/*.py"), *ROOT.glob("bench/**/*.py"),
                 *ROOT.glob("config/**/*.yaml"), *PAGES, ROOT / "bench" / "README.md"]:
        for m in re.finditer(r"math\.md\)? sections? (\d+)(?:(?:-| and )(\d+))?", path.read_text(encoding="utf-8")):
            cited.update(int(g) for g in m.groups() if g)
    assert cited and cited <= set(numbers), sorted(cited - set(numbers))
