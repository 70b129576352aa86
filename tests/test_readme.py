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


def using_it_commands() -> list[str]:
    """The commands of the README's "Using it" block, continuation lines joined, comments dropped."""
    (block,) = re.findall(r"## Using it.*?```bash\n(.*?)```", README, re.S)
    text = block.replace("\\\n", " ")
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    return [line.split(" #")[0].strip() for line in lines]


def test_using_it_commands_use_inputs_that_exist():
    for cmd in using_it_commands():
        words = cmd.split()
        for w in words:
            if w.startswith(("samples/", "tests/data/")):
                assert (ROOT / w).exists(), f"README runs {cmd!r} on missing {w}"
            assert not w.startswith("../shared"), f"README's Using it needs data outside the repo: {cmd!r}"


@pytest.mark.render
def test_using_it_commands_run_as_written_after_the_demo(tmp_path):
    """Every "Using it" command from a checkout's root after the two commands (the demo has filled
    out/demo/), in order; the window's two (gui, view) need a display and are left out."""
    import os
    import subprocess
    import sys

    if not (ROOT / "samples" / "creature").is_dir():
        pytest.skip("bundled sample samples/creature is missing")
    for name in ("samples", "tests"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / "out" / "demo").mkdir(parents=True)
    (tmp_path / "out" / "demo" / "creature.mmc").write_bytes(b"the demo's")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PY": sys.executable}
    shim = 'meshlab-motion() { "$PY" -m meshlab_motion "$@"; }; '
    ran = 0
    for cmd in using_it_commands():
        if cmd.split()[1] in ("gui", "view"):
            continue
        r = subprocess.run(["bash", "-c", shim + cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0 and "error:" not in r.stderr, f"{cmd}\n{r.stderr[-2000:]}"
        ran += 1
    assert ran >= 14


def _table_rows(text: str) -> list[list[str]]:
    """The cells of a Markdown table's rows (header first, the ---|--- line dropped)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
            if line.startswith("|")]
    return [r for r in rows if not all(set(c) <= set("-: ") for c in r)]


def _column_key(header: str) -> str:
    h = re.sub(r"\(.*?\)", "", header.replace("*", "")).lower().replace("bpvf", "")
    return h.replace("any order", "any").replace(" ", "")


def test_readme_rate_table_is_the_committed_benchmark_result():
    """Every figure of the README's rate table equals benchmarks/results/rd_summary.md's (issue 15 item 7:
    a README figure that its committed benchmark result does not back fails here)."""
    summary = (ROOT / "benchmarks" / "results" / "rd_summary.md").read_text()
    measured = {}  # (sequence, KG, column) -> cell
    for name, body in re.findall(r"^## (\S+)\n(.*?)(?=^## |\Z)", summary, re.S | re.M):
        table = next((t for t in re.findall(r"(^\| KG %.*?)(?:\n\n|\Z)", body, re.S | re.M)), None)
        if table is None:
            continue
        head, *rows = _table_rows(table)
        for r in rows:
            for h, cell in zip(head[1:], r[1:], strict=True):
                measured[name, r[0], _column_key(h)] = cell.split()[0]
    (table,) = re.findall(r"^(\| sequence \| KG % \|.*?)\n\n", README, re.S | re.M)
    head, *rows = _table_rows(table)
    seen, sequence = 0, None
    for r in rows:
        sequence = r[0].split()[0].split("-")[0] if r[0] else sequence
        for h, cell in zip(head[2:], r[2:], strict=True):
            if cell in ("—", "–", ""):
                continue
            key = (sequence, r[1], _column_key(h))
            assert key in measured, f"README rate table: {key} is not in rd_summary.md"
            assert cell.replace("*", "") == measured[key], (
                f"README rate table {key}: {cell} but benchmarks/results/rd_summary.md says {measured[key]}")
            seen += 1
    assert seen >= 30
