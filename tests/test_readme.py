"""The README keeps its promises: the two set-up commands, CI running the test one, its Python example."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DEMO = "bash scripts/bootstrap.sh demo"
TEST = "bash scripts/bootstrap.sh test"


def test_readme_gives_exactly_the_two_set_up_commands():
    (block,) = re.findall(r"## The two commands.*?```bash\n(.*?)```", README, re.S)
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == [DEMO, TEST]


def test_ci_calls_the_readme_test_command():
    lines = [x.strip() for x in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert TEST in lines
    assert lines[-1] == TEST  # its exit status is CI's


def test_no_placeholder_left():
    assert "PLACEHOLDER" not in README


def test_linked_files_exist():
    for target in re.findall(r"\]\(([^)#\s]+)\)", README):
        if "://" not in target:
            assert (ROOT / target).exists(), f"README links to missing {target}"


def test_python_example_runs(monkeypatch, capsys):
    if not (ROOT / "samples" / "creature").is_dir():
        pytest.skip("bundled sample samples/creature is missing")
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert blocks
    monkeypatch.chdir(ROOT)
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    m = re.search(r"(\d+) bytes, ([\d.]+) bpvf, KG ([\d.]+) %", out)
    assert m, out
    assert float(m.group(3)) <= 0.5 and 0.1 < float(m.group(2)) < 8
