"""Shared fixtures: float64 once (through importing rigjax) and the location of ../shared."""

from pathlib import Path

import pytest

import rigjax  # noqa: F401  (enables float64 once, at import of the numeric core)

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
REFERENCE = SHARED / "reference" / "pinocchio"
CORPUS = SHARED / "corpus"


def require_shared(*parts: str) -> Path:
    """Path under ../shared, or skip the test with a reason when it is absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs ../shared/{'/'.join(parts)} (reference data not present)")
    return p


@pytest.fixture
def shared_dir() -> Path:
    return require_shared()
