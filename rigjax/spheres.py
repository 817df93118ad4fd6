"""Discretization of the interior: medial-surface samples, greedy sphere packing and the sphere graph.

Follows Pinocchio's ``sampleMedialSurface``, ``packSpheres`` and ``connectSamples`` (Baran & Popovic
2007, section 3.1), vectorised over leaves, candidates and pairs with numpy and scipy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np
import scipy.sparse as sps
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ._x64 import float64
from .field import DistanceField, build_distance_field, trilinear_gradient, trilinear_value
from .graph import Graph, Spheres, graph_from_edges
from .params import FieldParams, MedialParams, SpheresParams, default_options

#: (8, 3) the cube's corner directions (+-1, +-1, +-1).
_SIGNS = np.array([[1 if (b >> a) & 1 else -1 for a in range(3)] for b in range(8)], dtype=np.float64)
_PAIRS = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)], dtype=np.int64)


#: Points of :func:`_min_dot` per batch: its temporaries take about 2.3 kB a point (every leaf of a
#: 13k-vertex mesh at once, ~40k, took ~90 MB); each point's result is independent of the batch.
_MIN_DOT_BATCH = 4096


def _min_dot(field: DistanceField, P: np.ndarray, rad: np.ndarray | float) -> np.ndarray:
    """Smallest pairwise cosine between the field's gradients at the 8 points P + rad * (+-1, +-1, +-1).

    P (M, 3), rad (M,) or scalar -> (M,). A zero gradient counts as a zero unit vector (dot 0).
    """
    rad = np.broadcast_to(np.asarray(rad, dtype=np.float64), (len(P),))
    out = np.empty(len(P))
    for a in range(0, len(P), _MIN_DOT_BATCH):
        b = min(a + _MIN_DOT_BATCH, len(P))
        Q = P[a:b, None, :] + rad[a:b, None, None] * _SIGNS[None]
        g = field.gradient(Q.reshape(-1, 3)).reshape(b - a, 8, 3)
        n = np.linalg.norm(g, axis=2, keepdims=True)
        g = np.divide(g, n, out=np.zeros_like(g), where=n > 0)
        out[a:b] = np.einsum("mpk,mpk->mp", g[:, _PAIRS[:, 0]], g[:, _PAIRS[:, 1]]).min(axis=1)
    return out


def _disagree(field, p, eps, sigma, slots, cell, min_dot, hess=None) -> np.ndarray:
    """(M,) bool: smallest pairwise cosine of the gradients at p + eps (+-1, +-1, +-1) <= min_dot.

    ``cell[tau]`` (M,) is the leaf holding the offsets whose coordinates in ``tau`` are negative (all
    coordinates outside ``sigma`` are off any cell boundary). ``hess`` (N,), optional: each node's
    :func:`_hessian_bound`, valid at least at the leaves in ``cell``. First one gradient per slot, at a
    representative offset, with a rigorous bound on how far the other offsets' directions can turn
    (second derivatives of the trilinear cell); only the undecided points get all 8 gradients.
    """
    lo_all, size_all, _, corners = field._np()
    spread = 2.0 * eps * np.sqrt(3 - bin(sigma).count("1"))  # offsets of one slot lie this close
    g, turn = [], []
    for tau in slots:
        c = cell[tau]
        sc = size_all[c]
        q = p + eps * _SIGNS[7 - tau]
        gt = trilinear_gradient(corners[c], (q - lo_all[c]) / sc[:, None], sc)
        n = np.linalg.norm(gt, axis=1)
        g.append(np.divide(gt, n[:, None], out=np.zeros_like(gt), where=n[:, None] > 0))
        # |change of the unit gradient| <= 2 |H| dx / |g|.
        hb = _hessian_bound(corners[c], sc) if hess is None else hess[c]
        with np.errstate(divide="ignore"):
            turn.append(np.where(n > 0, 2.0 * hb * spread / n, np.inf))
    g, turn = np.stack(g, 1), np.stack(turn, 1)
    a, b = np.triu_indices(len(slots), k=1)
    d = np.einsum("mpk,mpk->mp", g[:, a], g[:, b])
    slack = turn[:, a] + turn[:, b]
    lower = (d - slack).min(axis=1)
    if spread > 0:
        lower = np.minimum(lower, (1.0 - 2.0 * turn**2).min(axis=1))
    upper = (d + slack).min(axis=1)
    out = upper <= min_dot
    todo = np.flatnonzero(~out & ~(lower > min_dot))
    if len(todo):
        gg = np.empty((len(todo), 8, 3))
        for o in range(8):
            c = cell[(7 - o) & sigma][todo]
            sc = size_all[c]
            q = p[todo] + eps * _SIGNS[o]
            gg[:, o] = trilinear_gradient(corners[c], (q - lo_all[c]) / sc[:, None], sc)
        n = np.linalg.norm(gg, axis=2, keepdims=True)
        gg = np.divide(gg, n, out=np.zeros_like(gg), where=n > 0)
        out[todo] = np.einsum("mpk,mpk->mp", gg[:, _PAIRS[:, 0]], gg[:, _PAIRS[:, 1]]).min(axis=1) <= min_dot
    return out


def _hessian_bound(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(M,) bound on the spectral norm of the trilinear cell's Hessian over the cell (Frobenius)."""
    total = np.zeros(len(c))
    for a, b in ((0, 1), (0, 2), (1, 2)):
        ba, bb = 1 << a, 1 << b
        base = [0, 7 - ba - bb]  # the two values of the third coordinate's bit
        mixed = [np.abs(c[:, k + ba + bb] - c[:, k + ba] - c[:, k + bb] + c[:, k]) for k in base]
        total += np.maximum(*mixed) ** 2
    return np.sqrt(2.0 * total) / s**2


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


def medial_samples(
    field: DistanceField, tolerance: float | None = None, params: MedialParams | None = None
) -> Spheres:
    """Samples of the medial surface as spheres (centre, inside depth), largest first.

    For each octree leaf (centre c, half diagonal h) whose gradients at c + h (+-1, +-1, +-1) disagree
    (smallest pairwise cosine <= ``min_dot``), a grid of step ``tolerance`` on the three faces through
    the leaf's low corner is tested: a point p is kept if its depth -d(p) > ``min_depth_factor`` *
    tolerance and the gradients at p + ``offset_factor`` * tolerance (+-1, +-1, +-1) disagree.

    Parameters
    ----------
    field : DistanceField.
    tolerance : float, grid step (normalized units), the field's build tolerance; default
        ``default_options().field.tolerance``.
    params : MedialParams, default ``default_options().medial``.

    Returns
    -------
    Spheres, centres (S, 3) and radii (S,) = depth, sorted by decreasing radius (stable).

    Notes
    -----
    A grid point lies on its leaf's low faces; its 8 offset points fall in at most 2^k cells, k = the
    number of coordinates on a low face, as long as the other coordinates are further than the offset
    from every cell boundary (with the default tolerance they are always > 7e-6 away; points where
    that fails are tested offset by offset). Each cell is located once, one gradient per cell bounds
    the others by the cell's second derivatives, and only undecided points get all 8 gradients: the
    result is the point-by-point definition's (the tests check it against brute force).
    """
    tol = float(default_options().field.tolerance if tolerance is None else tolerance)
    mp = default_options().medial if params is None else params
    min_depth = float(mp.min_depth_factor) * tol
    min_dot = float(mp.min_dot)
    eps = tol * float(mp.offset_factor)
    lo_all, size_all, _, corners = field._np()
    cmin = corners.min(axis=1)
    leaf = field.leaf_nodes()
    size = size_all[leaf]
    centre = lo_all[leaf] + 0.5 * size[:, None]
    leaf = leaf[_min_dot(field, centre, size * (0.5 * np.sqrt(3.0))) <= min_dot]
    size = size_all[leaf]
    P, depth, owner, on = [], [], [], []
    for s in np.unique(size):
        nodes = leaf[size == s]
        # Pinocchio's loop "for (x = lo; x <= hi; x += step)"; s / step is never an integer here.
        grid = _face_grid(int(np.floor(s / tol + 1e-9)) + 1)
        X = (lo_all[nodes][:, None, :] + grid[None] * tol).reshape(-1, 3)
        # A point on a low face is evaluated in the cell below it (split planes go down), where the
        # interpolant is at least the smallest corner value: skip the cells that cannot be deep enough.
        cell = field.locate(X)
        idx = np.flatnonzero(cmin[cell] < -min_depth)
        c = cell[idx]
        d = -trilinear_value(corners[c], (X[idx] - lo_all[c]) / size_all[c][:, None])
        good = d > min_depth
        idx = idx[good]
        P.append(X[idx])
        depth.append(d[good])
        owner.append(nodes[idx // len(grid)])
        on.append(grid[idx % len(grid)] == 0)
    if not P:
        return Spheres(np.zeros((0, 3)), np.zeros(0))
    P, depth, owner, on = (np.concatenate(x) for x in (P, depth, owner, on))
    # Group the points by which coordinates lie on a low face (bit a of sigma). The cell holding an
    # offset point p + eps * sign depends only on the signs of those coordinates (slot tau = the bits
    # with sign -1), so each slot is located once.
    mask = on @ np.array([1, 2, 4])
    # The Hessian bound is per cell: computed once per leaf instead of once per point and slot.
    leaves = field.leaf_nodes()
    hess = np.zeros(len(size_all))
    hess[leaves] = _hessian_bound(corners[leaves], size_all[leaves])
    keep = np.zeros(len(P), dtype=bool)
    R = float(1 << field.depth)  # every cell boundary is a multiple of 1 / R
    near = np.abs(P * R - np.round(P * R)) <= eps * R * (1 + 1e-9)
    odd = np.flatnonzero((near & ~on).any(axis=1))
    if len(odd):
        keep[odd] = _min_dot(field, P[odd], eps) <= min_dot
        mask[odd] = 0
    for sigma in range(1, 8):
        rows = np.flatnonzero(mask == sigma)
        if len(rows) == 0:
            continue
        p = P[rows]
        slots = [tau for tau in range(8) if tau & ~sigma == 0]
        cell = {0: owner[rows]}
        for tau in slots[1:]:
            cell[tau] = field.locate(p + eps * _SIGNS[7 - tau])
        keep[rows] = _disagree(field, p, eps, sigma, slots, cell, min_dot, hess)
    P, depth = P[keep], depth[keep]
    # A point on the faces of two leaves (possible when the step divides the cell sizes) counts once.
    _, first = np.unique(P, axis=0, return_index=True)
    first = np.sort(first)
    P, depth = P[first], depth[first]
    order = np.argsort(-depth, kind="stable")
    return Spheres(P[order], depth[order])


def pack_spheres(
    samples: Spheres, max_spheres: int | None = None, params: SpheresParams | None = None
) -> Spheres:
    """Greedy packing, largest first: keep a sample unless its centre is strictly inside a kept sphere.

    Like Pinocchio, the loop stops once more than ``max_spheres`` are kept, so at most
    ``max_spheres + 1`` come back. ``samples`` must be sorted by decreasing radius.
    ``max_spheres`` overrides ``params.max_spheres`` (``params`` default ``default_options().spheres``).
    """
    params = default_options().spheres if params is None else params
    cap = int(params.max_spheres if max_spheres is None else max_spheres)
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


def build_graph(spheres: Spheres, field: DistanceField, params: SpheresParams | None = None) -> Graph:
    """Connect packed spheres (Pinocchio's ``connectSamples``).

    An edge joins i and j if the spheres intersect (|ci - cj| < ri + rj); otherwise if the pair is a
    Gabriel pair (no other centre strictly inside the ball with diameter ci-cj) and the field stays
    <= -``graph_depth_fraction`` * min(ri, rj) at ``graph_samples`` points along the segment
    (``params``: SpheresParams, default ``default_options().spheres``).
    """
    sp = default_options().spheres if params is None else params
    n_samples = int(sp.graph_samples)
    frac = float(sp.graph_depth_fraction)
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


def _labels(n: int, edges: np.ndarray) -> np.ndarray:
    """(n,) connected-component label of each sphere."""
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    A = sps.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(A, directed=False)[1]


def bridge_components(graph: Graph, field: DistanceField, params: SpheresParams | None = None) -> np.ndarray:
    """Edges that join the sphere graph's components across small gaps (not in the original).

    A character made of separate parts (head, torso, hands, clothing) that touch or almost touch
    falls apart into components: Pinocchio's graph only joins intersecting spheres and Gabriel
    pairs whose segment stays deep inside. A pair (i, j) of spheres in different components is a
    bridge candidate when ``|ci - cj| < (ri + rj) * bridge_radius_factor + bridge_gap`` and the field
    along the segment never exceeds ``bridge_gap / 2`` (the segment leaves the volume by at most
    half the gap: it crosses a contact or a thin slit, not open air). Candidates are taken by
    increasing sphere-surface gap ``|ci - cj| - ri - rj``, one per merge of two components
    (Kruskal), so a part hangs where it is closest to the body. Far accessories (a held sword, a hat
    brim above the head) have gaps large next to the spheres' radii and stay separate.

    Returns (B, 2) int64 edges ``i < j`` (none when ``bridge_radius_factor <= 1`` and
    ``bridge_gap == 0``: the original's graph).
    """
    sp = default_options().spheres if params is None else params
    factor, gap = float(sp.bridge_radius_factor), float(sp.bridge_gap)
    C, r, n = graph.centres, graph.radii, graph.n
    none = np.zeros((0, 2), dtype=np.int64)
    if n < 2 or (factor <= 1.0 and gap <= 0.0):
        return none
    lab = _labels(n, graph.edges)
    if lab.max() == 0:
        return none
    i, j = np.triu_indices(n, k=1)
    d = np.linalg.norm(C[i] - C[j], axis=1)
    cand = (lab[i] != lab[j]) & (d < (r[i] + r[j]) * factor + gap)
    i, j, d = i[cand], j[cand], d[cand]
    if len(i) == 0:
        return none
    t = np.linspace(0.0, 1.0, int(sp.graph_samples))
    X = C[i][:, None, :] + t[None, :, None] * (C[j] - C[i])[:, None, :]
    ok = (field.value(X.reshape(-1, 3)).reshape(len(i), -1) <= 0.5 * gap).all(axis=1)
    i, j, d = i[ok], j[ok], d[ok]
    order = np.argsort(d - r[i] - r[j], kind="stable")
    root = np.arange(lab.max() + 1)

    def find(a):
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    out = []
    for k in order:
        a, b = find(lab[i[k]]), find(lab[j[k]])
        if a != b:
            root[max(a, b)] = min(a, b)
            out.append((i[k], j[k]))
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def small_components(graph: Graph, params: SpheresParams | None = None) -> np.ndarray:
    """(n,) bool, spheres of components whose volume (sum of r^3) is below
    ``drop_component_fraction`` of the largest component's (buttons, eyes, loose props); these are
    dropped from the graph (not in the original)."""
    sp = default_options().spheres if params is None else params
    frac = float(sp.drop_component_fraction)
    if graph.n == 0 or frac <= 0:
        return np.zeros(graph.n, dtype=bool)
    lab = _labels(graph.n, graph.edges)
    vol = np.bincount(lab, weights=graph.radii**3)
    return vol[lab] < frac * vol.max()


def join_parts(spheres: Spheres, graph: Graph, field: DistanceField, params: SpheresParams | None = None):
    """The graph with :func:`bridge_components`' bridges added and :func:`small_components` dropped.

    Returns (Spheres kept, Graph over them, dict ``bridges``, ``dropped_spheres``,
    ``components_before``). Sphere order (decreasing radius) is kept.
    """
    bridges = bridge_components(graph, field, params)
    edges = np.concatenate([graph.edges, bridges]) if len(bridges) else graph.edges
    info = {"bridges": len(bridges), "dropped_spheres": 0,
            "components_before": int(_labels(graph.n, graph.edges).max() + 1) if graph.n else 0}
    if len(bridges):
        graph = graph_from_edges(graph.centres, graph.radii, edges)
    drop = small_components(graph, params)
    if drop.any():
        keep = np.flatnonzero(~drop)
        new = np.full(graph.n, -1, dtype=np.int64)
        new[keep] = np.arange(len(keep))
        e = new[graph.edges]
        e = e[(e >= 0).all(axis=1)]
        spheres = Spheres(spheres.centres[keep], spheres.radii[keep])
        graph = graph_from_edges(spheres.centres, spheres.radii, e)
        info["dropped_spheres"] = int(drop.sum())
    return spheres, graph, info


def mirror_plane_x(centres: np.ndarray, radii: np.ndarray, span: float = 0.1, steps: int = 81) -> float:
    """x of the plane x = x0 that best mirrors the spheres (not in the original).

    centres (n, 3), radii (n,) (normalized units, the character facing +z so that left and right are
    along x). x0 minimises the r^3-weighted mean distance from each centre mirrored in the plane to
    the nearest centre, over ``steps`` planes within ``span`` of the r^3-weighted median x. A held
    prop or a shield moves the weighted median, not the best mirror.
    """
    C, r = np.asarray(centres, dtype=np.float64), np.asarray(radii, dtype=np.float64)
    if len(C) == 0:
        return 0.0
    w = r**3
    order = np.argsort(C[:, 0], kind="stable")
    cw = np.cumsum(w[order])
    med = float(C[order[min(np.searchsorted(cw, 0.5 * cw[-1]), len(C) - 1)], 0])
    tree = cKDTree(C)
    xs = med + np.linspace(-span, span, steps)
    cost = np.empty(len(xs))
    for k, x0 in enumerate(xs):
        M = C.copy()
        M[:, 0] = 2.0 * x0 - M[:, 0]
        cost[k] = np.dot(w, tree.query(M)[0])
    return float(xs[int(np.argmin(cost))])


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
        ``medial``, ``spheres`` (kept), ``edges``, ``graph_components`` (after joining parts),
        ``graph_components_before`` (Pinocchio's graph), ``bridges``, ``dropped_spheres``.
    """

    field: DistanceField
    medial: Spheres
    spheres: Spheres
    graph: Graph
    timings: dict = dc_field(default_factory=dict)
    counts: dict = dc_field(default_factory=dict)


@float64
def discretize(
    mesh,
    *,
    field: FieldParams | None = None,
    medial: MedialParams | None = None,
    spheres: SpheresParams | None = None,
) -> Discretization:
    """Distance field, medial samples, sphere packing and graph of a normalized mesh; the graph's
    separate parts are then joined across small gaps and tiny components dropped (:func:`join_parts`).

    ``field``, ``medial``, ``spheres``: the parameters of each step (default the sections of
    :func:`rigjax.params.default_options`).
    """
    opts = default_options()
    fp = opts.field if field is None else field
    timings = {}
    t0 = time.perf_counter()
    dist = build_distance_field(mesh, params=fp)
    t1 = time.perf_counter()
    samples = medial_samples(dist, fp.tolerance, medial)
    t2 = time.perf_counter()
    packed = pack_spheres(samples, params=spheres)
    t3 = time.perf_counter()
    graph = build_graph(packed, dist, spheres)
    packed, graph, joined = join_parts(packed, graph, dist, spheres)
    t4 = time.perf_counter()
    timings.update(distfield=t1 - t0, medial=t2 - t1, pack=t3 - t2, graph=t4 - t3)
    st = dist.stats
    n = graph.n
    A = sps.coo_matrix((np.ones(len(graph.edges)), tuple(graph.edges.T)), shape=(n, n))
    counts = {
        "octree_nodes": st["nodes"],
        "octree_leaves": st["leaves"],
        "octree_maxlevel": st["max_level"],
        "exact_queries": st["exact_queries"],
        "medial": len(samples),
        "spheres": len(packed),
        "edges": len(graph.edges),
        "graph_components": int(connected_components(A, directed=False)[0]) if n else 0,
        "graph_components_before": joined["components_before"],
        "bridges": joined["bridges"],
        "dropped_spheres": joined["dropped_spheres"],
    }
    return Discretization(dist, samples, packed, graph, timings, counts)
