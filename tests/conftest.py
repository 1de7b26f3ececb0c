"""Shared fixtures: real garments shipped in tests/data, and ../shared/data when present."""
from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
DATA = TESTS / "data"
# more real garments, kept out of tests/data so that the tests building all of tests/data keep their counts
EXTRA = TESTS / "data_extra"
SIM_FIXTURES = sorted(p for p in (DATA / "sim").iterdir() if p.is_dir())
SPEC_FIXTURES = sorted(p for p in (DATA / "specs").iterdir() if p.is_dir())
SHARED = TESTS.parent.parent / "shared" / "data"


def shared_dir(sub: str) -> Path:
    """A folder of ../shared/data, or skip the test when the shared data is not beside the repo."""
    p = SHARED / sub
    if not p.is_dir():
        pytest.skip(f"{p} not present")
    return p


def spec_file(folder: Path) -> Path:
    return folder / f"{folder.name}_specification.json"


@pytest.fixture(params=SIM_FIXTURES, ids=lambda p: p.name)
def sim_folder(request) -> Path:
    return request.param


@pytest.fixture(params=SIM_FIXTURES + SPEC_FIXTURES, ids=lambda p: p.name)
def any_folder(request) -> Path:
    return request.param
