"""Pinocchio's demo output formats, ``skeleton.out`` and ``attachment.out`` (read and write).

``skeleton.out``: one line per joint, ``idx x y z prev`` (``prev`` is -1 for the root), the
coordinates in the input mesh's frame, printed like C++'s default ``ostream`` (``%g``, 6
significant digits) where that reads back as the same double, else with the fewest digits that do
(so a joint at 1e7 keeps its digits; a file the original wrote is rewritten byte for byte).
``attachment.out``: one line per vertex (post-load vertex order), one weight per bone (bone b =
joint b+1 to its parent), each rounded as ``floor(0.5 + w * 1e4) / 1e4`` and followed by a space.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import SkinningError

__all__ = [
    "format_exact",
    "format_number",
    "read_attachment_out",
    "read_skeleton_out",
    "round_weight",
    "write_attachment_out",
    "write_skeleton_out",
]


def format_number(x: float) -> str:
    """``x`` as C++'s default ``ostream << double`` prints it (``%g``, 6 significant digits)."""
    return f"{float(x):g}"


def format_exact(x: float) -> str:
    """``x`` in ``%g`` style with 6 significant digits or more: the fewest that read back as ``x``."""
    x = float(x)
    for digits in range(6, 18):
        s = f"{x:.{digits}g}"
        if float(s) == x:
            return s
    return repr(x)  # not reached for finite doubles (17 digits always round-trip)


def round_weight(w: np.ndarray) -> np.ndarray:
    """Pinocchio's weight rounding ``floor(0.5 + w * 1e4) / 1e4``, any shape."""
    return np.floor(0.5 + np.asarray(w, dtype=np.float64) * 1e4) / 1e4


def write_skeleton_out(path: str | Path, joints: np.ndarray, parents) -> Path:
    """Write ``skeleton.out``.

    Parameters
    ----------
    path : output file.
    joints : (J, 3) float, joint positions in input coordinates.
    parents : (J,) int, parent index, -1 for the root.
    """
    path = Path(path)
    J = np.asarray(joints, dtype=np.float64)
    P = np.asarray(parents).astype(np.int64).reshape(-1)
    if J.ndim != 2 or J.shape[1] != 3 or len(J) != len(P):
        raise SkinningError(f"{path}: joints must be (J, 3) with J parents, got {J.shape} and {P.shape}")
    if not np.all(np.isfinite(J)):
        raise SkinningError(f"{path}: joint positions are not finite")
    lines = [
        f"{i} {format_exact(x)} {format_exact(y)} {format_exact(z)} {int(p)}\n"
        for i, ((x, y, z), p) in enumerate(zip(J, P))
    ]
    path.write_text("".join(lines))
    return path


def _lines(path: Path) -> list[str]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SkinningError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SkinningError(f"{path}: cannot read ({e})") from None
    return text.splitlines()


def read_skeleton_out(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``skeleton.out``: ``(joints (J, 3) float64 input coordinates, parents (J,) int64)``.

    Raises :class:`~rigjax.errors.SkinningError` naming the file and line on malformed input
    (wrong token count, non-numbers, indices out of order, a parent that is not an earlier joint).
    """
    path = Path(path)
    joints, parents = [], []
    for n, line in enumerate(_lines(path), start=1):
        tok = line.split()
        if not tok:
            continue
        if len(tok) != 5:
            raise SkinningError(f"{path}:{n}: expected 'idx x y z prev', got {len(tok)} fields")
        try:
            idx, prev = int(tok[0]), int(tok[4])
            xyz = [float(t) for t in tok[1:4]]
        except ValueError:
            raise SkinningError(f"{path}:{n}: not numbers: {line.strip()!r}") from None
        if idx != len(joints):
            raise SkinningError(f"{path}:{n}: joint index {idx}, expected {len(joints)}")
        if not all(math.isfinite(v) for v in xyz):
            raise SkinningError(f"{path}:{n}: joint position is not finite")
        if not (prev == -1 if idx == 0 else 0 <= prev < idx):
            want = "-1 for the root" if idx == 0 else f"an earlier joint in [0, {idx})"
            raise SkinningError(f"{path}:{n}: parent {prev} must be {want}")
        joints.append(xyz)
        parents.append(prev)
    if not joints:
        raise SkinningError(f"{path}: no joints")
    return np.asarray(joints, dtype=np.float64), np.asarray(parents, dtype=np.int64)


def write_attachment_out(path: str | Path, weights: np.ndarray) -> Path:
    """Write ``attachment.out``.

    Parameters
    ----------
    path : output file.
    weights : (V, B) float, per-vertex bone weights in post-load vertex order (B = J - 1).
    """
    path = Path(path)
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2 or not np.all(np.isfinite(W)):
        raise SkinningError(f"{path}: weights must be a finite (V, B) array, got shape {W.shape}")
    R = round_weight(W)
    # Each distinct rounded value formatted once (at most ~1e4 of them); k / 1e4 needs at most 5
    # digits, so this is the original's '%g' text.
    uniq, inv = np.unique(R, return_inverse=True)
    strs = np.array([format_exact(u) + " " for u in uniq], dtype=object)[inv.reshape(R.shape)]
    path.write_text("".join("".join(row) + "\n" for row in strs))
    return path


def read_attachment_out(path: str | Path, n_bones: int | None = None) -> np.ndarray:
    """Read ``attachment.out``: ``(V, B) float64`` weights.

    ``n_bones`` (optional) is checked against every line. Raises
    :class:`~rigjax.errors.SkinningError` naming the file and line when a line has a different
    number of weights than the first, holds a non-number, or a weight outside [0, 1].
    """
    path = Path(path)
    rows = []
    width = n_bones
    for n, line in enumerate(_lines(path), start=1):
        tok = line.split()
        if not tok:
            raise SkinningError(f"{path}:{n}: empty line (every vertex needs a line of weights)")
        if width is None:
            width = len(tok)
        if len(tok) != width:
            raise SkinningError(f"{path}:{n}: {len(tok)} weights, expected {width}")
        try:
            row = [float(t) for t in tok]
        except ValueError:
            raise SkinningError(f"{path}:{n}: not numbers: {line.strip()[:60]!r}") from None
        if not all(0.0 <= v <= 1.0 for v in row):  # also rejects nan
            raise SkinningError(f"{path}:{n}: weights must lie in [0, 1]")
        rows.append(row)
    if not rows:
        raise SkinningError(f"{path}: no vertices")
    return np.asarray(rows, dtype=np.float64)
