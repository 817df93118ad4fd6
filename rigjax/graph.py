"""The sphere graph: spheres (centres, radii), edges, all-pairs shortest paths (scipy.sparse.csgraph)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path


@dataclass(frozen=True, eq=False)
class Spheres:
    """Spheres sorted by decreasing radius.

    Attributes
    ----------
    centres : (S, 3) float64, normalized coordinates.
    radii : (S,) float64, inside depth of each centre (normalized units).
    """

    centres: np.ndarray
    radii: np.ndarray

    def __len__(self) -> int:
        return len(self.radii)


@dataclass(frozen=True, eq=False)
class Graph:
    """The graph over packed spheres with all-pairs shortest paths.

    Attributes
    ----------
    centres : (n, 3) float64 and radii : (n,) float64, the graph's vertices (packed spheres).
    edges : (E, 2) int64, undirected, ``i < j``.
    dist : (n, n) float64, shortest-path length along edges (``inf`` when unreachable).
    predecessors : (n, n) int64, scipy's predecessor matrix (``-9999`` for none).
    neighbours : tuple of n int64 arrays, adjacency lists.
    """

    centres: np.ndarray
    radii: np.ndarray
    edges: np.ndarray
    dist: np.ndarray
    predecessors: np.ndarray
    neighbours: tuple

    @property
    def n(self) -> int:
        return len(self.radii)

    def path(self, i: int, j: int) -> list[int]:
        """Shortest path from sphere ``i`` to sphere ``j``, both included ([] if unreachable)."""
        if i == j:
            return [i]
        if not np.isfinite(self.dist[i, j]):
            return []
        out = [j]
        cur = j
        while cur != i:
            cur = int(self.predecessors[i, cur])
            out.append(cur)
        return out[::-1]

    def is_connected(self) -> bool:
        return bool(np.isfinite(self.dist[0]).all()) if self.n else False


def graph_from_edges(centres, radii, edges) -> Graph:
    """Build a :class:`Graph` from spheres and an edge list; weights are Euclidean lengths."""
    centres = np.asarray(centres, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    n = len(radii)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(edges):
        edges = np.unique(np.sort(edges, axis=1), axis=0)
        edges = edges[edges[:, 0] != edges[:, 1]]
    w = np.linalg.norm(centres[edges[:, 0]] - centres[edges[:, 1]], axis=1)
    # csgraph treats explicit zeros as missing edges; coincident centres get a tiny length.
    w = np.maximum(w, 1e-12)
    A = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    dist, pred = shortest_path(A, method="D", directed=False, return_predecessors=True)
    nbrs = [[] for _ in range(n)]
    for a, b in edges:
        nbrs[a].append(b)
        nbrs[b].append(a)
    neighbours = tuple(np.asarray(sorted(x), dtype=np.int64) for x in nbrs)
    return Graph(centres, radii, edges, dist, pred.astype(np.int64), neighbours)
