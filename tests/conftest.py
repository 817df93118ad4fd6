"""Shared fixtures: float64 once for the tests' own arrays, and the location of ../shared.

rigjax itself runs in float64 without this (inside ``jax.enable_x64``); tests/test_package.py
checks that in a fresh process with the flag off.
"""

from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)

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
