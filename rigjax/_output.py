"""Checks of the command line's paths that need no numeric module (it runs them before JAX loads)."""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from .errors import RigError

#: The mesh formats :func:`rigjax.mesh.load_mesh` reads (a folder or pattern of a batch keeps these).
SUPPORTED_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")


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


def _natural(path: Path):
    """Sort key: Model9 before Model10."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", str(path))]


def expand_meshes(items: Iterable[str | os.PathLike]) -> list[Path]:
    """Files, folders (their mesh files, not recursive) and glob patterns (``**`` recurses) -> mesh
    paths, in argument order, folders and patterns sorted naturally, each file once. A file that
    does not exist stays (its row will say so); a folder or pattern with no mesh is a RigError."""
    out, seen = [], set()
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted((q for q in p.iterdir() if q.is_file() and q.suffix.lower() in SUPPORTED_SUFFIXES),
                           key=_natural)
            if not found:
                raise RigError(f"{p}: no mesh files in this folder ({' '.join(SUPPORTED_SUFFIXES)})")
        elif is_pattern(str(item)):
            hits = (Path(q) for q in glob.glob(str(item), recursive=True))
            found = sorted((q for q in hits if q.is_file() and q.suffix.lower() in SUPPORTED_SUFFIXES),
                           key=_natural)
            if not found:
                raise RigError(f"{item}: no mesh file matches this pattern")
        else:
            found = [p]
        for q in found:
            key = os.path.abspath(q)
            if key not in seen:
                seen.add(key)
                out.append(q)
    return out
