"""Set-up scripts and import hygiene: .ci/run calls the README's test command; imports stay light."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_exactly_the_readme_test_command():
    text = (ROOT / ".ci" / "run").read_text()
    lines = [x for x in text.splitlines() if x.strip() and not x.startswith("#!")]
    assert lines[0] == "set -euo pipefail"
    assert lines[1].startswith("cd ") and len(lines) == 3
    assert lines[2] == "bash scripts/bootstrap.sh test"


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash not available")
def test_bootstrap_parses_and_rejects_unknown_modes():
    script = ROOT / "scripts" / "bootstrap.sh"
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    r = subprocess.run(["bash", str(script), "bogus"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "usage: bash scripts/bootstrap.sh" in r.stderr
    text = script.read_text()
    assert "# ---- DEMO" in text  # the one line later issues change is marked
    assert 'if [ "$rc" -eq 5 ]' in text  # "no tests collected" is a failure


def test_import_does_not_pull_pymeshlab_or_open3d():
    code = "import sys, meshlab_motion; print(sorted(m for m in ('pymeshlab', 'open3d') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
