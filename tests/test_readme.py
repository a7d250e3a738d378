"""The README's 'calling the planner from your own JAX code' example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    block = re.search(
        r"<!-- readme-example: start.*?```python\n(.*?)```.*?<!-- readme-example: end -->",
        text,
        flags=re.S,
    )
    assert block, "README.md lost its marked example"
    return block.group(1)


@pytest.mark.slow  # the example as written: the paper-size planner (K=256, H=30, M=3) on 8 envs
def test_readme_example_runs(monkeypatch):
    monkeypatch.chdir(ROOT)  # the example loads the shipped checkpoint by relative path
    namespace: dict = {}
    exec(compile(readme_example(), "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["actions"].shape == (8, 2)


# Markdown links and images: [text](target) or ![alt](target), target without spaces.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def heading_anchors(markdown: str) -> set[str]:
    """GitHub's anchors for the headings of ``markdown``: lower case, punctuation dropped,
    spaces to hyphens (repeated headings, which GitHub numbers, are not needed here)."""
    anchors = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *$", markdown, flags=re.M):
        text = re.sub(r"[^\w\- ]", "", heading.lower())
        anchors.add(text.replace(" ", "-"))
    return anchors


def test_front_page_stays_short_and_keeps_its_headline_markers():
    text = (ROOT / "README.md").read_text()
    assert len(text) <= 10_000
    start, end = text.index("<!-- headline-table -->"), text.index("<!-- /headline-table -->")
    assert start < end
    # It leads with the paper's perception regime and names the deployable one (SPEC §2).
    headline = text[start:end]
    assert "`simulator`" in headline and "`lidar`" in headline
    assert headline.index("`simulator`") < headline.index("`lidar`")


def test_links_in_readme_and_docs_resolve():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for page in pages:
        for target in LINK.findall(page.read_text()):
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                broken.append(f"{page.name}: {target}")
            elif (
                anchor and file.suffix == ".md" and anchor not in heading_anchors(file.read_text())
            ):
                broken.append(f"{page.name}: {target} (no such heading)")
    assert not broken, broken
