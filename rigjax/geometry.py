"""Small geometry helpers shared by the stages (one copy of each).

numpy unless the name ends in ``_jax``. Rotations follow the right-hand rule, angles in radians.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def next_pow2(n: int, minimum: int = 1) -> int:
    """The smallest power of two >= ``n`` and >= ``minimum`` (padded sizes: jit compiles per
    bucket, not per mesh)."""
    return max(int(minimum), 1 << max(0, int(n) - 1).bit_length())


def point_segment_distances(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distances (N, K) from points ``P`` (N, 3) to the segments ``A[k]``-``B[k]`` (K, 3).

    A zero-length segment is its point."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    A = np.asarray(A, dtype=np.float64).reshape(-1, 3)
    B = np.asarray(B, dtype=np.float64).reshape(-1, 3)
    D = B - A
    l2 = np.einsum("kd,kd->k", D, D)
    V = P[:, None, :] - A[None, :, :]
    t = np.einsum("nkd,kd->nk", V, D) / np.where(l2 > 0, l2, 1.0)[None]
    t = np.clip(np.where(l2[None] > 0, t, 0.0), 0.0, 1.0)
    Q = A[None] + t[..., None] * D[None]
    return np.linalg.norm(P[:, None, :] - Q, axis=2)


def point_segment_distance_jax(x, a, b):
    """Distance of points ``x`` (..., n, 3) to segments ``a``-``b`` (..., 3) -> (..., n) (JAX).

    A zero-length segment is its point (the division is guarded, so gradients stay finite)."""
    ab = b - a
    t = (
        jnp.einsum("...nk,...k->...n", x - a[..., None, :], ab)
        / jnp.maximum(jnp.sum(ab**2, axis=-1), 1e-30)[..., None]
    )
    q = a[..., None, :] + jnp.clip(t, 0.0, 1.0)[..., None] * ab[..., None, :]
    return jnp.sqrt(jnp.sum((x - q) ** 2, axis=-1))


def rotation_about_axis(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (3,), any length > 0 (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    n = np.linalg.norm(a)
    if not n > 0 or not np.isfinite(n):
        raise ValueError(f"rotation axis must be a finite non-zero 3-vector, got {axis!r}")
    k = a / n
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def map_hints(hints, point, scale: float = 1.0):
    """``{name: (x, y, z) | ((x, y, z), radius)}`` with every point mapped by ``point`` (a function
    of a (3,) array) and every radius multiplied by ``scale``; None or {} as they are."""
    if not hints:
        return hints
    out = {}
    for k, v in hints.items():
        if isinstance(v, tuple | list) and len(v) == 2 and np.ndim(v[0]) == 1:
            out[k] = (tuple(point(np.asarray(v[0], float))), float(v[1]) * scale)
        else:
            out[k] = tuple(point(np.asarray(v, float)))
    return out


#: Signed unit axes by name.
AXES = {
    f"{s}{c}": (1.0 if s == "+" else -1.0) * np.eye(3)[i] for i, c in enumerate("xyz") for s in "+-"
}


def axis_vector(name: str) -> np.ndarray:
    """``"x" | "+x" | "-y" | ...`` -> the signed unit vector (3,). Raises ValueError otherwise."""
    key = name.strip().lower()
    key = key if key[:1] in "+-" else "+" + key
    if key not in AXES:
        raise ValueError(f"axis must be one of +x, -x, +y, -y, +z, -z, got {name!r}")
    return AXES[key].copy()


def embedding_span(joints, vertices) -> float:
    """Bbox diagonal of the joints (J, 3) over the mesh's (V, 3), in one frame: how much of the
    character a skeleton covers (the verdict's ``span``; a collapsed embedding covers a part)."""
    ext = np.linalg.norm(np.ptp(np.asarray(vertices, dtype=np.float64), axis=0))
    return float(np.linalg.norm(np.ptp(np.asarray(joints, dtype=np.float64), axis=0)) / max(ext, 1e-12))


def foot_lift(joints, feet, vertices, clearance=None) -> float | None:
    """How far the highest foot stands above the mesh's lowest point, as a fraction of the mesh
    height (the y extent; y is up): 0 when every foot is on the ground. ``joints`` (J, 3) and
    ``vertices`` (V, 3) in one frame; ``feet`` (J,) bool (Skeleton.feet); ``clearance`` (J,) how
    far below each joint its foot's surface lies (e.g. the radius of its sphere: a joint inside a
    thick leg stands that high on a foot that touches the ground), default 0. None without feet."""
    f = np.flatnonzero(np.asarray(feet, dtype=bool))
    if not len(f):
        return None
    y = np.asarray(vertices, dtype=np.float64)[:, 1]
    h = np.asarray(joints, dtype=np.float64)[f, 1]
    if clearance is not None:
        h = h - np.asarray(clearance, dtype=np.float64)[f]
    return float(max(0.0, h.max() - y.min()) / max(float(np.ptp(y)), 1e-12))
