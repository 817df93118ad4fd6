"""Checks of the command line's paths that need no numeric module (it runs them before JAX loads)."""

from __future__ import annotations

import glob
import os
from collections.abc import Sequence
from pathlib import Path

from .errors import RigError


def check_output_folder(out: str | Path) -> Path:
    """Raise :class:`RigError` at once if a rig cannot be saved to ``out`` (a file, a folder under a
    file, or no write access to the nearest existing folder); creates nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RigError(f"{out}: the output exists and is not a folder")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise RigError(f"{out}: cannot create the output folder ({probe} is a file)")
    # The rig is written to a temporary folder beside ``out`` (see Rig.save).
    where = out.resolve().parent if out.exists() else probe
    if not os.access(where, os.W_OK | os.X_OK):
        raise RigError(f"{out}: cannot write the output folder (no write access to {where})")
    return out


def is_pattern(item: str) -> bool:
    return glob.has_magic(item) and not Path(item).exists()


def is_batch(items: Sequence[str | os.PathLike]) -> bool:
    """Whether ``rigjax rig`` arguments are a batch: several, a folder or a glob pattern (one plain
    file keeps the one-mesh layout: ``--out`` is the rig folder itself)."""
    if len(items) != 1:
        return True
    item = str(items[0])
    return Path(item).is_dir() or is_pattern(item)
