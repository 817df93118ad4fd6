"""Mesh intake: read (trimesh), weld, drop degenerate faces, normalize, diagnose.

Normalized coordinates follow Pinocchio: the mesh is centred in the unit cube with its longest
bounding-box side 0.9, ``normalized = input * scale + offset``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._config import stage_params
from .errors import MeshError

SUPPORTED_SUFFIXES = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf")


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in normalized coordinates.

    Attributes
    ----------
    vertices : (V, 3) float64, normalized coordinates.
    faces : (F, 3) int64.
    scale : float and offset : (3,) float64, ``normalized = input * scale + offset``.
    input_to_mesh : (V_in,) int64, for each vertex of the input file its welded vertex index.
    source : str, where the mesh came from (a path or ``"<arrays>"``).
    diagnostics : dict, components, boundary / non-manifold edges, what was repaired.
    """

    vertices: np.ndarray
    faces: np.ndarray
    scale: float
    offset: np.ndarray
    input_to_mesh: np.ndarray
    source: str = "<arrays>"
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def to_input(self, points: np.ndarray) -> np.ndarray:
        """Normalized -> input coordinates, any (..., 3)."""
        return (np.asarray(points) - self.offset) / self.scale

    def to_normalized(self, points: np.ndarray) -> np.ndarray:
        """Input -> normalized coordinates, any (..., 3)."""
        return np.asarray(points) * self.scale + self.offset

    @property
    def input_vertices(self) -> np.ndarray:
        return self.to_input(self.vertices)


def _read(path: Path):
    import trimesh

    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if path.is_dir():
        raise MeshError(f"{path}: is a directory, not a mesh file")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshError(
            f"{path}: unsupported format {path.suffix!r} (use {', '.join(SUPPORTED_SUFFIXES)})"
        )
    try:
        loaded = trimesh.load(str(path), process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if isinstance(loaded, trimesh.Scene):
        # Merge every geometry with its node transform applied.
        try:
            loaded = loaded.to_geometry() if hasattr(loaded, "to_geometry") else loaded.dump(concatenate=True)
        except Exception as e:
            raise MeshError(f"{path}: cannot merge the scene's meshes ({e})") from None
    if not hasattr(loaded, "faces") or not hasattr(loaded, "vertices"):
        raise MeshError(f"{path}: contains no triangle mesh")
    return np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64)


def load_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (OBJ, OFF, PLY, STL, GLB/glTF) and prepare it. Raises :class:`MeshError`."""
    path = Path(path)
    V, F = _read(path)
    return mesh_from_arrays(V, F, source=str(path))


def mesh_from_arrays(vertices, faces, source: str = "<arrays>") -> Mesh:
    """Prepare a mesh given as arrays: weld exact duplicates, drop degenerate faces, normalize."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError(f"{source}: no vertices (expected an (n, 3) array, got shape {V.shape})")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshError(f"{source}: no triangles (expected an (m, 3) array, got shape {F.shape})")
    if not np.all(np.isfinite(V)):
        raise MeshError(f"{source}: {int((~np.isfinite(V)).any(1).sum())} vertices are not finite")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{source}: face indices out of range [0, {len(V)})")
    diag: dict[str, Any] = {"input_vertices": int(len(V)), "input_faces": int(len(F))}
    # Weld exactly coincident vertices, keeping first-occurrence order.
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    input_to_mesh = rank[inverse]
    Vw = V[np.sort(first)]
    Fw = input_to_mesh[F]
    diag["welded_vertices"] = int(len(V) - len(Vw))
    # Drop degenerate (repeated index or zero-area) faces and duplicate faces.
    rep = (Fw[:, 0] == Fw[:, 1]) | (Fw[:, 1] == Fw[:, 2]) | (Fw[:, 0] == Fw[:, 2])
    area2 = np.linalg.norm(np.cross(Vw[Fw[:, 1]] - Vw[Fw[:, 0]], Vw[Fw[:, 2]] - Vw[Fw[:, 0]]), axis=1)
    degenerate = rep | (area2 <= 1e-14 * max(1.0, float(np.ptp(Vw, axis=0).max()) ** 2))
    _, uniq = np.unique(np.sort(Fw, axis=1), axis=0, return_index=True)
    dup = np.ones(len(Fw), bool)
    dup[uniq] = False
    keep = ~degenerate & ~dup
    diag["degenerate_faces_removed"] = int(degenerate.sum())
    diag["duplicate_faces_removed"] = int((dup & ~degenerate).sum())
    Fw = Fw[keep]
    if len(Fw) == 0:
        raise MeshError(f"{source}: every triangle is degenerate")
    lo, hi = Vw.min(0), Vw.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise MeshError(f"{source}: zero extent (all vertices coincide)")
    side = stage_params("normalize").get("longest_side", 0.9)
    scale = side / extent
    offset = 0.5 - 0.5 * (lo + hi) * scale
    Vn = Vw * scale + offset
    diag.update(_topology(Fw, len(Vn)))
    return Mesh(Vn, Fw, float(scale), offset, input_to_mesh.astype(np.int64), source, diag)


def _topology(F: np.ndarray, n_vertices: int) -> dict[str, Any]:
    """Connected components, boundary and non-manifold edges, unreferenced vertices."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    used = np.zeros(n_vertices, bool)
    used[F.ravel()] = True
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    n_comp, labels = connected_components(A, directed=False)
    n_comp_used = len(np.unique(labels[used]))
    return {
        "vertices": int(n_vertices),
        "faces": int(len(F)),
        "components": int(n_comp_used),
        "boundary_edges": int((counts == 1).sum()),
        "non_manifold_edges": int((counts > 2).sum()),
        "unreferenced_vertices": int((~used).sum()),
        "watertight": bool((counts == 2).all()),
    }
