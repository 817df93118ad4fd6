"""Discretization of the interior: medial-surface samples, greedy sphere packing and the sphere graph.

Follows Pinocchio's ``sampleMedialSurface``, ``packSpheres`` and ``connectSamples`` (Baran & Popovic
2007, section 3.1), vectorised over leaves, candidates and pairs with numpy and scipy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field as dc_field

import numpy as np
import scipy.sparse as sps
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ._config import stage_params
from .field import DistanceField, _trilinear_weights, build_distance_field, trilinear_gradient
from .graph import Graph, Spheres, graph_from_edges

#: (8, 3) the cube's corner directions (+-1, +-1, +-1).
_SIGNS = np.array([[1 if (b >> a) & 1 else -1 for a in range(3)] for b in range(8)], dtype=np.float64)
_PAIRS = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)], dtype=np.int64)


def _min_dot(field: DistanceField, P: np.ndarray, rad: np.ndarray | float) -> np.ndarray:
    """Smallest pairwise cosine between the field's gradients at the 8 points P + rad * (+-1, +-1, +-1).

    P (M, 3), rad (M,) or scalar -> (M,). A zero gradient counts as a zero unit vector (dot 0).
    """
    rad = np.broadcast_to(np.asarray(rad, dtype=np.float64), (len(P),))
    Q = P[:, None, :] + rad[:, None, None] * _SIGNS[None]
    g = field.gradient(Q.reshape(-1, 3)).reshape(len(P), 8, 3)
    n = np.linalg.norm(g, axis=2, keepdims=True)
    g = np.divide(g, n, out=np.zeros_like(g), where=n > 0)
    dots = np.einsum("mpk,mpk->mp", g[:, _PAIRS[:, 0]], g[:, _PAIRS[:, 1]])
    return dots.min(axis=1)


def _face_grid(n: int) -> np.ndarray:
    """(3 n^2 - 3 n + 1, 3) integer steps of the grids on the three faces through a cell's low corner.

    Points shared by two faces (the edges through the corner) appear once.
    """
    i, j = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    z = np.zeros_like(i)
    xy = np.stack([i, j, z], 1)  # face z = lo
    yz = np.stack([z, i, j], 1)[j > 0]  # face x = lo, without its z = lo edge
    xz = np.stack([i, z, j], 1)[(i > 0) & (j > 0)]  # face y = lo, without both edges
    return np.concatenate([xy, yz, xz])


def medial_samples(field: DistanceField, tolerance: float | None = None, params: dict | None = None) -> Spheres:
    """Samples of the medial surface as spheres (centre, inside depth), largest first.

    For each octree leaf (centre c, half diagonal h) whose gradients at c + h (+-1, +-1, +-1) disagree
    (smallest pairwise cosine <= ``min_dot``), a grid of step ``tolerance`` on the three faces through
    the leaf's low corner is tested: a point p is kept if its depth -d(p) > ``min_depth_factor`` *
    tolerance and the gradients at p + tolerance/1000 (+-1, +-1, +-1) disagree.

    Parameters
    ----------
    field : DistanceField.
    tolerance : float, grid step (normalized units); default ``[field] tolerance``.
    params : dict of stage sections overriding ``configs/stages.toml`` (uses ``[medial]``).

    Returns
    -------
    Spheres, centres (S, 3) and radii (S,) = depth, sorted by decreasing radius (stable).

    Notes
    -----
    A grid point lies on its leaf's low faces; its 8 offset points fall in at most 2^k cells, k = the
    number of coordinates on a low face (an off-face coordinate is always > 7e-6 from any cell
    boundary, more than the offset). The gradient is evaluated once per such cell, at the offset
    point with the + sign in the off-face coordinates; the other offset points of the same cell differ
    by O(1e-6) in position, so the smallest cosine is the original's up to that.
    """
    tol = float(stage_params("field", params)["tolerance"] if tolerance is None else tolerance)
    mp = stage_params("medial", params)
    min_depth = float(mp["min_depth_factor"]) * tol
    min_dot = float(mp["min_dot"])
    eps = tol * 0.001
    lo_all, size_all, _, corners = field._np()
    leaf = field.leaf_nodes()
    # A point of a leaf's low faces is evaluated in that leaf, where the interpolant is bounded by the
    # corner values: leaves with no corner deeper than min_depth can yield nothing.
    leaf = leaf[corners[leaf].min(axis=1) < -min_depth]
    size = size_all[leaf]
    centre = lo_all[leaf] + 0.5 * size[:, None]
    leaf = leaf[_min_dot(field, centre, size * (0.5 * np.sqrt(3.0))) <= min_dot]
    size = size_all[leaf]
    P, depth, owner, on = [], [], [], []
    for s in np.unique(size):
        nodes = leaf[size == s]
        # Pinocchio's loop "for (x = lo; x <= hi; x += step)"; s / step is never an integer here.
        grid = _face_grid(int(np.floor(s / tol + 1e-9)) + 1)
        t = grid * (tol / s)
        d = -(corners[nodes] @ _trilinear_weights(t).T)  # (leaves, grid points), inside the owner
        li, gi = np.nonzero(d > min_depth)
        P.append(lo_all[nodes[li]] + grid[gi] * tol)
        depth.append(d[li, gi])
        owner.append(nodes[li])
        on.append(grid[gi] == 0)
    if not P:
        return Spheres(np.zeros((0, 3)), np.zeros(0))
    P, depth, owner, on = (np.concatenate(x) for x in (P, depth, owner, on))
    # Group the points by which coordinates lie on a low face (bit a); the cells around p are then the
    # slots tau within that mask (bit a of tau: offset -eps in coordinate a; slot 0 is the owner).
    mask = on @ np.array([1, 2, 4])
    keep = np.zeros(len(P), dtype=bool)
    for sigma in range(1, 8):
        rows = np.flatnonzero(mask == sigma)
        if len(rows) == 0:
            continue
        slots = [tau for tau in range(8) if tau & ~sigma == 0]
        o = owner[rows]
        s = size_all[o]
        g = [trilinear_gradient(corners[o], (P[rows] + eps - lo_all[o]) / s[:, None], s)]
        for tau in slots[1:]:
            sign = np.where((tau >> np.arange(3)) & 1, -1.0, 1.0)
            g.append(field.gradient(P[rows] + eps * sign))
        g = np.stack(g, axis=1)
        n = np.linalg.norm(g, axis=2, keepdims=True)
        g = np.divide(g, n, out=np.zeros_like(g), where=n > 0)
        a, b = np.triu_indices(len(slots), k=1)
        keep[rows] = np.einsum("mpk,mpk->mp", g[:, a], g[:, b]).min(axis=1) <= min_dot
    P, depth = P[keep], depth[keep]
    order = np.argsort(-depth, kind="stable")
    return Spheres(P[order], depth[order])


def pack_spheres(samples: Spheres, max_spheres: int | None = None, params: dict | None = None) -> Spheres:
    """Greedy packing, largest first: keep a sample unless its centre is strictly inside a kept sphere.

    Like Pinocchio, the loop stops once more than ``max_spheres`` are kept, so at most
    ``max_spheres + 1`` come back. ``samples`` must be sorted by decreasing radius.
    """
    cap = int(stage_params("spheres", params)["max_spheres"] if max_spheres is None else max_spheres)
    C, r = samples.centres, samples.radii
    covered = np.zeros(len(r), dtype=bool)
    kept: list[int] = []
    start = 0
    # Each round accepts the first sample not covered so far, then marks what its sphere covers:
    # equivalent to the sequential loop, with one vectorised pass per accepted sphere.
    while len(kept) <= cap:
        rest = np.flatnonzero(~covered[start:])
        if len(rest) == 0:
            break
        i = start + int(rest[0])
        kept.append(i)
        d2 = np.sum((C[i + 1 :] - C[i]) ** 2, axis=1)
        covered[i + 1 :] |= d2 < r[i] ** 2
        start = i + 1
    idx = np.asarray(kept, dtype=np.int64)
    return Spheres(C[idx], r[idx])


def _gabriel(C: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(P,) bool: no other centre strictly inside the ball with diameter C[i]-C[j], for (P, 2) pairs."""
    if len(pairs) == 0:
        return np.zeros(0, dtype=bool)
    tree = cKDTree(C)
    i, j = pairs[:, 0], pairs[:, 1]
    mid = 0.5 * (C[i] + C[j])
    # The nearest centre other than i and j is among the 3 nearest to the midpoint.
    k = min(3, len(C))
    _, nn = tree.query(mid, k=k)
    nn = nn.reshape(len(pairs), k)
    ok = np.ones(len(pairs), dtype=bool)
    for col in range(k):
        o = nn[:, col]
        other = (o != i) & (o != j)
        # Strictly inside the diametral ball <=> the angle at c_o is obtuse.
        inside = np.einsum("pk,pk->p", C[i] - C[o], C[j] - C[o]) < 0
        ok &= ~(other & inside)
    return ok


def build_graph(spheres: Spheres, field: DistanceField, params: dict | None = None) -> Graph:
    """Connect packed spheres (Pinocchio's ``connectSamples``).

    An edge joins i and j if the spheres intersect (|ci - cj| < ri + rj); otherwise if the pair is a
    Gabriel pair (no other centre strictly inside the ball with diameter ci-cj) and the field stays
    <= -``graph_depth_fraction`` * min(ri, rj) at ``graph_samples`` points along the segment.
    """
    sp = stage_params("spheres", params)
    n_samples = int(sp["graph_samples"])
    frac = float(sp["graph_depth_fraction"])
    C, r = spheres.centres, spheres.radii
    n = len(r)
    i, j = np.triu_indices(n, k=1)
    d2 = np.sum((C[i] - C[j]) ** 2, axis=1)
    touch = d2 < (r[i] + r[j]) ** 2
    edges = [np.stack([i[touch], j[touch]], 1)]
    pairs = np.stack([i[~touch], j[~touch]], 1)
    pairs = pairs[_gabriel(C, pairs)]
    if len(pairs):
        limit = -frac * np.minimum(r[pairs[:, 0]], r[pairs[:, 1]])
        t = np.linspace(0.0, 1.0, n_samples)
        # A coarse subset of the samples first (every pair must pass all of them), then the rest.
        coarse = np.zeros(n_samples, dtype=bool)
        coarse[:: max(1, n_samples // 10)] = True
        alive = np.ones(len(pairs), dtype=bool)
        for sel in (coarse, ~coarse):
            idx = np.flatnonzero(alive)
            if len(idx) == 0 or not sel.any():
                continue
            a, b = C[pairs[idx, 0]], C[pairs[idx, 1]]
            X = a[:, None, :] + t[sel][None, :, None] * (b - a)[:, None, :]
            v = field.value(X.reshape(-1, 3)).reshape(len(idx), -1)
            alive[idx] = (v <= limit[idx, None]).all(axis=1)
        edges.append(pairs[alive])
    return graph_from_edges(C, r, np.concatenate(edges).reshape(-1, 2))


@dataclass(frozen=True, eq=False)
class Discretization:
    """Everything the discretization produces.

    Attributes
    ----------
    field : DistanceField.
    medial : Spheres, all medial samples (largest first).
    spheres : Spheres, the packed spheres (the graph's vertices).
    graph : Graph.
    timings : dict, seconds per stage: ``distfield``, ``medial``, ``pack``, ``graph``.
    counts : dict, ``octree_nodes``, ``octree_leaves``, ``octree_maxlevel``, ``exact_queries``,
        ``medial``, ``spheres``, ``edges``, ``graph_components``.
    """

    field: DistanceField
    medial: Spheres
    spheres: Spheres
    graph: Graph
    timings: dict = dc_field(default_factory=dict)
    counts: dict = dc_field(default_factory=dict)


def discretize(mesh, params: dict | None = None) -> Discretization:
    """Distance field, medial samples, sphere packing and graph of a normalized mesh.

    ``params`` maps stage sections (``field``, ``medial``, ``spheres``) to overrides of
    ``configs/stages.toml``.
    """
    fp = stage_params("field", params)
    timings = {}
    t0 = time.perf_counter()
    field = build_distance_field(mesh, fp["tolerance"], fp["max_depth"])
    t1 = time.perf_counter()
    medial = medial_samples(field, fp["tolerance"], params)
    t2 = time.perf_counter()
    spheres = pack_spheres(medial, params=params)
    t3 = time.perf_counter()
    graph = build_graph(spheres, field, params)
    t4 = time.perf_counter()
    timings.update(distfield=t1 - t0, medial=t2 - t1, pack=t3 - t2, graph=t4 - t3)
    st = field.stats
    n = graph.n
    A = sps.coo_matrix((np.ones(len(graph.edges)), tuple(graph.edges.T)), shape=(n, n))
    counts = {
        "octree_nodes": st["nodes"],
        "octree_leaves": st["leaves"],
        "octree_maxlevel": st["max_level"],
        "exact_queries": st["exact_queries"],
        "medial": len(medial),
        "spheres": len(spheres),
        "edges": len(graph.edges),
        "graph_components": int(connected_components(A, directed=False)[0]) if n else 0,
    }
    return Discretization(field, medial, spheres, graph, timings, counts)
