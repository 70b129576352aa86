"""Shared fixtures: the real sequences in ../shared/data (skipped when absent) and the bundled sample."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data").resolve()
SAMPLES = ROOT / "samples"


def shared_sequence(name: str) -> Path:
    """Path of a real sequence in ../shared/data, or skip the test with the reason."""
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real data {name!r} not present at {path} (../shared/data is not part of the repo)")
    return path


@pytest.fixture
def horse_dir() -> Path:
    return shared_sequence("horse-gallop")


@pytest.fixture
def cow_dir() -> Path:
    return shared_sequence("cow")


@pytest.fixture
def camel_dir() -> Path:
    return shared_sequence("camel-remeshed")
