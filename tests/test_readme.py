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
