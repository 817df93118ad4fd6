"""Adaptive-octree signed distance field (negative inside), as in Pinocchio's ``constructDistanceField``.

The octree covers the unit cube [0, 1]^3 (normalized coordinates). Each node stores the exact signed
distance at its 8 corners and is evaluated by trilinear interpolation. A node is split when, at any of
its 19 non-corner lattice points (edge midpoints, face centres, centre), the interpolant is off by
more than ``tolerance``; the root is always split, nodes at ``max_depth`` never are, and cells entirely
outside the mesh (centre distance > half diagonal) are not refined.

The tree is built level by level: every exact query of a level (unsigned distance from a libigl AABB
tree, sign from the fast generalized winding number) is one batched call, deduplicated on the integer
lattice of the finest level. The children's corners are the parent's 27 lattice points, so no value
is ever queried twice. On closed meshes the signed distance is 1-Lipschitz, so the corner values bound
it at the 19 other lattice points; a point whose bounds already keep the interpolation error within
``tolerance`` is only queried when its cell splits anyway. This halves the queries and gives the same
tree as testing every point (the tests check both).

Corner ``b`` of a node (0..7) is the corner ``lo + size * (b & 1, (b >> 1) & 1, (b >> 2) & 1)``; the
8 children of a node are stored contiguously from ``child[node]`` in the same octant order.
"""

from __future__ import annotations

import math

import equinox as eqx
import igl
import jax
import jax.numpy as jnp
import numpy as np

from ._x64 import float64
from .geometry import next_pow2
from .params import FieldParams, default_options

_BITS = np.array([1, 2, 4], dtype=np.int64)
#: Fewest padded octree nodes: the next power of two above twice the largest dev-blob octree (45k
#: nodes, 13k-vertex meshes), so meshes of that class share one shape and compile the lookups once.
NODE_BUCKET = 1 << 17
#: (8, 3) corner offsets in octant order.
_CORNERS = ((np.arange(8)[:, None] >> np.arange(3)) & 1).astype(np.int64)
#: (27, 3) the 3x3x3 lattice of a cell in half-cell units; index a + 3b + 9c.
_LATTICE = np.stack(np.meshgrid(np.arange(3), np.arange(3), np.arange(3), indexing="ij"), -1)
_LATTICE = _LATTICE.transpose(2, 1, 0, 3).reshape(27, 3).astype(np.int64)
_LATTICE_CORNER = np.all(_LATTICE % 2 == 0, axis=1)  # 8 corners of the cell
_LATTICE_INNER = np.flatnonzero(~_LATTICE_CORNER)  # the 19 non-corner points
_LATTICE_CENTRE = 13  # (1, 1, 1)


def _trilinear_weights(t: np.ndarray) -> np.ndarray:
    """(M, 3) local coordinates in [0, 1] -> (M, 8) trilinear weights in corner order."""
    w = np.where(_CORNERS[None, :, :] == 1, t[:, None, :], 1.0 - t[:, None, :])
    return w.prod(axis=2)


def trilinear_value(c: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trilinear interpolation: corner values (M, 8) at local coordinates (M, 3) in [0, 1] -> (M,)."""
    tx, ty, tz = t[:, 0:1], t[:, 1:2], t[:, 2:3]
    a = c[:, 0::2] + tx * (c[:, 1::2] - c[:, 0::2])  # (M, 4): along x; corners (y, z) = 00 10 01 11
    b = a[:, 0::2] + ty * (a[:, 1::2] - a[:, 0::2])  # (M, 2): along y
    return b[:, 0] + tz[:, 0] * (b[:, 1] - b[:, 0])


def trilinear_gradient(c: np.ndarray, t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Gradient of the trilinear interpolant: corners (M, 8), local coords (M, 3), edge (M,) -> (M, 3)."""
    g = np.empty((len(c), 3))
    for axis in range(3):
        # Differences along `axis`, then bilinear interpolation over the other two axes.
        step = 1 << axis
        lower = [b for b in range(8) if not b & step]
        d = c[:, [b + step for b in lower]] - c[:, lower]  # (M, 4), ordered by the other two bits
        u, w = (t[:, a] for a in range(3) if a != axis)
        e = d[:, 0::2] + u[:, None] * (d[:, 1::2] - d[:, 0::2])
        g[:, axis] = (e[:, 0] + w * (e[:, 1] - e[:, 0])) / s
    return g


#: (27, 8) the interpolant's weights at the cell's lattice points.
_LATTICE_WEIGHTS = _trilinear_weights(_LATTICE / 2.0)
#: (8, 8): the parent-lattice index of child o's corner b.
_CHILD_CORNER = np.array(
    [[int(np.dot(_CORNERS[o] + _CORNERS[b], [1, 3, 9])) for b in range(8)] for o in range(8)]
)


class SignedDistance:
    """Exact signed distance to a triangle mesh (negative inside), libigl's trees built once.

    The magnitude is the exact point-to-triangle distance through an ``igl.AABB``. ``sign_type``
    picks the inside test: ``"fast_winding_number"`` (default; a cached
    ``igl.FastWindingNumberBVH``, > 0.5 is inside, robust on open or self-intersecting meshes and
    several components; its error ~4e-3 matters only on the surface, where the sign does not),
    ``"winding_number"`` (exact, ~7x slower) or ``"pseudonormal"`` (exact on closed manifold meshes
    only).

    With the winding number on a closed mesh (``closed``, default: every edge has two faces), a
    point inherits the sign of a known "witness" point when the segment between them cannot cross
    the surface (one of the two lies in the other's empty ball); the winding number is then
    computed only for the rest. On open meshes it varies continuously, so every point gets its own.

    ``queries`` counts the points asked, ``winding_queries`` those that needed a winding number.
    """

    SIGN_TYPES = ("fast_winding_number", "winding_number", "pseudonormal")

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        sign_type: str = "fast_winding_number",
        closed: bool | None = None,
    ):
        if sign_type not in self.SIGN_TYPES:
            raise ValueError(f"unknown sign_type {sign_type!r} (use one of {', '.join(self.SIGN_TYPES)})")
        self.sign_type = sign_type
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.F = np.ascontiguousarray(faces, dtype=np.int64)
        self._aabb = igl.AABB()
        self._aabb.init(self.V, self.F)
        self._wn = None
        if sign_type == "fast_winding_number":
            self._wn = igl.FastWindingNumberBVH()
            self._wn.init(self.V, self.F, 2)
        self._closed = None if closed is None else bool(closed)
        self.queries = 0
        self.winding_queries = 0

    @property
    def closed(self) -> bool:
        """Every undirected edge is shared by exactly two faces (computed once, when first asked)."""
        if self._closed is None:
            self._closed = _is_closed(self.F)
        return self._closed

    def __call__(self, P: np.ndarray, witness_points=None, witness_values=None) -> np.ndarray:
        """Signed distances of (N, 3) points -> (N,) (normalized units).

        ``witness_points`` (N, K, 3) with signed ``witness_values`` (N, K), optional: nearby points
        whose signed distance is known, used for the sign on closed meshes.
        """
        P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
        self.queries += len(P)
        if len(P) == 0:
            return np.zeros(0)
        if self.sign_type == "pseudonormal":
            t = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
            return np.asarray(igl.signed_distance(P, self.V, self.F, sign_type=t)[0], dtype=np.float64)
        # Queried in Morton order (the answers do not depend on it): neighbouring queries walk the
        # same tree nodes, ~20% faster on big meshes.
        order = np.argsort(_morton(P), kind="stable")
        d = np.empty(len(P))
        d[order] = np.sqrt(np.maximum(self._aabb.squared_distance(self.V, self.F, P[order])[0], 0.0))
        sign = np.zeros(len(P))
        if witness_points is not None and self.closed:
            gap = np.linalg.norm(witness_points - P[:, None, :], axis=2)
            # Strictly inside one of the two empty balls (with a margin for rounding).
            ok = (gap < np.maximum(d[:, None], np.abs(witness_values)) * (1 - 1e-9) - 1e-12) & (
                witness_values != 0
            )
            has = ok.any(axis=1)
            k = ok.argmax(axis=1)
            sign[has] = np.sign(witness_values[has, k[has]])
        todo = np.flatnonzero(sign == 0)
        if len(todo):
            self.winding_queries += len(todo)
            if self._wn is not None:
                w = np.asarray(self._wn.winding_number(P[todo]))
            else:
                w = np.asarray(igl.winding_number(self.V, self.F, P[todo]))
            sign[todo] = np.where(w > 0.5, -1.0, 1.0)
        return sign * d

    def value(self, P: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N,) signed distances (the ``value`` of a scalar field)."""
        return self(P)


def _morton(P: np.ndarray, bits: int = 10) -> np.ndarray:
    """(N,) int64 Morton (Z-order) codes of (N, 3) points on a 2^bits grid over their bounding box."""
    lo, hi = P.min(axis=0), P.max(axis=0)
    scale = (1 << bits) / np.where(hi > lo, hi - lo, 1.0)
    q = np.clip(((P - lo) * scale).astype(np.int64), 0, (1 << bits) - 1)
    code = np.zeros(len(P), dtype=np.int64)
    for b in range(bits):
        for axis in range(3):
            code |= ((q[:, axis] >> b) & 1) << (3 * b + axis)
    return code


def _is_closed(F: np.ndarray) -> bool:
    """Every undirected edge is shared by exactly two faces (watertight, edge-manifold)."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    # One int64 key per edge: np.unique(axis=0) is ~10x slower (seconds at 1M faces).
    _, counts = np.unique(e[:, 0] * (int(F.max(initial=0)) + 1) + e[:, 1], return_counts=True)
    return bool(len(counts)) and bool((counts == 2).all())


#: Level of the lookup table that replaces the first descent steps (32^3 entries).
_TABLE_LEVEL = 5


class DistanceField(eqx.Module):
    """An adaptive octree of trilinear cells over [0, 1]^3, padded to a power-of-two node count.

    Attributes
    ----------
    lo : (N, 3) float64, lower corner of each node (normalized units).
    size : (N,) float64, edge length of each node.
    child : (N,) int64, index of the first of the node's 8 contiguous children, or -1 for a leaf.
    corners : (N, 8) float64, exact signed distance at the node's corners (octant order).
    table : (8^table_level,) int64, the node reached from the root after ``table_level`` levels for
        each cell of the uniform grid at that level (index i + k (j + k l), k = 2^table_level).
    counts : (5,) int64, ``nodes, leaves, max_level, exact_queries, winding_queries`` (:attr:`stats`).
    depth : int (static), the descent length used by lookups (the build's ``max_depth``).
    table_level : int (static), level of the lookup table that replaces the first descent steps.

    Rows past ``stats["nodes"]`` are padding, never reached by a lookup.
    """

    lo: jax.Array
    size: jax.Array
    child: jax.Array
    corners: jax.Array
    table: jax.Array
    counts: jax.Array
    depth: int = eqx.field(static=True)
    table_level: int = eqx.field(static=True)

    @property
    def stats(self) -> dict[str, int]:
        """``nodes`` (real octree nodes), ``leaves``, ``max_level``, ``exact_queries`` (distance queries),
        ``winding_queries`` (of those, how many needed a winding number for the sign)."""
        c = np.asarray(self.counts)
        keys = ("nodes", "leaves", "max_level", "exact_queries", "winding_queries")
        return {k: int(v) for k, v in zip(keys, c)}

    # ---- numpy side -------------------------------------------------------------------------------

    def _np(self):
        return np.asarray(self.lo), np.asarray(self.size), np.asarray(self.child), np.asarray(self.corners)

    def locate(self, q: np.ndarray) -> np.ndarray:
        """(M, 3) points inside [0, 1]^3 -> (M,) leaf node index (a point on a split plane goes down)."""
        lo, size, child, _ = self._np()
        k = 1 << self.table_level
        ijk = np.clip(np.ceil(q * k).astype(np.int64) - 1, 0, k - 1)  # exact: k is a power of two
        node = np.asarray(self.table)[ijk[:, 0] + k * (ijk[:, 1] + k * ijk[:, 2])]
        active = np.flatnonzero(child[node] >= 0)
        for _ in range(self.depth - self.table_level):
            if len(active) == 0:
                break
            n = node[active]
            # The octant, one axis at a time (~3x faster than (q > mid) @ _BITS on an (M, 3) array).
            half, corner, qa = 0.5 * size[n], lo[n], q[active]
            n = child[n]
            for axis in range(3):
                n += (qa[:, axis] > corner[:, axis] + half).astype(np.int64) << axis
            node[active] = n
            active = active[child[n] >= 0]
        return node

    def _local(self, P: np.ndarray):
        P = np.asarray(P, dtype=np.float64)
        shape = P.shape[:-1]
        P = P.reshape(-1, 3)
        q = np.clip(P, 0.0, 1.0)
        node = self.locate(q)
        lo, size, _, corners = self._np()
        s = size[node]
        t = np.clip((q - lo[node]) / s[:, None], 0.0, 1.0)
        return shape, P, q, t, s, corners[node]

    def value(self, P: np.ndarray) -> np.ndarray:
        """Interpolated signed distance at (..., 3) points -> (...,); outside the box, plus the gap."""
        shape, P, q, t, _, c = self._local(P)
        return (trilinear_value(c, t) + np.linalg.norm(P - q, axis=1)).reshape(shape)

    def gradient(self, P: np.ndarray) -> np.ndarray:
        """Gradient of the interpolant at (..., 3) points -> (..., 3) (per normalized unit)."""
        shape, P, q, t, s, c = self._local(P)
        g = trilinear_gradient(c, t, s)
        gap = P - q
        out = np.linalg.norm(gap, axis=1)
        has = out > 0
        if has.any():
            g[gap != 0] = 0.0
            g[has] += gap[has] / out[has, None]
        return g.reshape(shape + (3,))

    def leaf_nodes(self) -> np.ndarray:
        """(L,) int64 node indices of the leaves, in node order."""
        return np.flatnonzero(np.asarray(self.child)[: self.stats["nodes"]] < 0)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """Leaf cells: centres (L, 3) and half diagonals (L,), in node order."""
        lo, size, _, _ = self._np()
        leaf = self.leaf_nodes()
        return lo[leaf] + 0.5 * size[leaf, None], size[leaf] * (0.5 * math.sqrt(3.0))

    # ---- JAX side ---------------------------------------------------------------------------------

    def sdf(self, x: jax.Array) -> jax.Array:
        """Interpolated signed distance at (..., 3) points -> (...,). JAX: jit-able, differentiable in x.

        Outside [0, 1]^3 the value is that at the clamped point plus the distance to the box.
        """
        x = jnp.asarray(x)
        shape = x.shape[:-1]
        x = x.reshape(-1, 3)
        q = jnp.clip(x, 0.0, 1.0)
        bits = jnp.asarray(_BITS)
        k = 1 << self.table_level
        ijk = jnp.clip(jnp.ceil(q * k).astype(jnp.int64) - 1, 0, k - 1)

        def descend(_, node):
            c = self.child[node]
            mid = self.lo[node] + 0.5 * self.size[node][:, None]
            octant = jnp.sum(jnp.where(q > mid, bits, 0), axis=1)
            # the carry keeps its dtype: a field unpickled outside x64 holds int32 index arrays
            return jnp.where(c >= 0, c + octant, node).astype(node.dtype)

        node = self.table[ijk[:, 0] + k * (ijk[:, 1] + k * ijk[:, 2])]
        node = jax.lax.fori_loop(0, self.depth - self.table_level, descend, node)
        # No clip on t: it is in [0, 1] up to rounding, and clip would halve gradients on cell faces.
        t = (q - self.lo[node]) / self.size[node][:, None]
        corner = jnp.asarray(_CORNERS)
        w = jnp.prod(jnp.where(corner[None] == 1, t[:, None, :], 1.0 - t[:, None, :]), axis=2)
        v = jnp.sum(w * self.corners[node], axis=1)
        gap2 = jnp.sum((x - q) ** 2, axis=1)
        # sqrt has an infinite derivative at 0; the double where keeps the gradient finite inside.
        gap = jnp.where(gap2 > 0, jnp.sqrt(jnp.where(gap2 > 0, gap2, 1.0)), 0.0)
        return (v + gap).reshape(shape)


@float64
@eqx.filter_jit
def field_value(field: DistanceField, x: jax.Array) -> jax.Array:
    """Interpolated signed distance, (..., 3) -> (...,). JAX, jit-compiled, differentiable in x."""
    return field.sdf(x)


@float64
@eqx.filter_jit
def field_gradient(field: DistanceField, x: jax.Array) -> jax.Array:
    """Gradient of the interpolated signed distance, (..., 3) -> (..., 3). JAX, jit-compiled."""
    return jax.grad(lambda y: jnp.sum(field.sdf(y)))(jnp.asarray(x, dtype=jnp.float64))


@float64
def build_distance_field(
    mesh,
    tolerance: float | None = None,
    max_depth: int | None = None,
    *,
    params: FieldParams | None = None,
) -> DistanceField:
    """Build the adaptive octree distance field of a normalized mesh.

    Parameters
    ----------
    mesh : :class:`rigjax.mesh.Mesh` (or anything with ``vertices`` (V, 3) and ``faces`` (F, 3)),
        normalized coordinates.
    tolerance : float, split when the interpolant is off by more than this (normalized units);
        overrides ``params.tolerance``.
    max_depth : int, deepest octree level (root = 0); overrides ``params.max_depth``.
    params : FieldParams, default ``default_options().field``.

    Returns
    -------
    DistanceField, with ``stats`` = nodes, leaves, max level, exact queries.
    """
    params = default_options().field if params is None else params
    tol = float(params.tolerance if tolerance is None else tolerance)
    depth = int(params.max_depth if max_depth is None else max_depth)
    exact = SignedDistance(mesh.vertices, mesh.faces)
    R = 1 << depth  # integer lattice: one unit = 1 / 2^depth
    stride = np.array([1, R + 1, (R + 1) ** 2], dtype=np.int64)
    inner = _LATTICE_INNER
    w_inner = _LATTICE_WEIGHTS[inner]  # (19, 8)
    # (19, 8) distance from each non-corner lattice point to each corner, in cell edges.
    d_inner = np.linalg.norm(_LATTICE[inner, None, :] / 2.0 - _CORNERS[None], axis=2)
    margin = 1e-12  # rounding allowance on the certified bounds (normalized units)

    los, sizes, childs, corner_vals = [], [], [], []
    ilo = np.zeros((1, 3), dtype=np.int64)
    vals = exact(_CORNERS.astype(np.float64))[None, :]
    offset, max_level = 0, 0  # offset: index of the level's first node in the flat arrays
    for level in range(depth + 1):
        n = len(ilo)
        s = R >> level  # cell edge in lattice units
        h = s / R  # cell edge in normalized units
        child = np.full(n, -1, dtype=np.int64)
        split = np.zeros(0, dtype=np.int64)
        if level < depth:
            lat = np.full((n, 27), np.nan)
            lat[:, _LATTICE_CORNER] = vals[:, [int(np.dot(l // 2, _BITS)) for l in _LATTICE[_LATTICE_CORNER]]]
            cache = _LevelCache(exact, ilo, vals, s, R, stride)
            if level == 0:
                split = np.arange(n)  # the root is always split
            else:
                # einsum, not a BLAS matmul: OpenBLAS's threads (woken by a (n, 8) x (8, 19) product) spin
                # on the other core and slowed the exact queries by ~20% on 2 busy cores.
                interp = np.einsum("nb,jb->nj", vals, w_inner)  # (n, 19)
                if exact.closed:
                    # The signed distance of a closed surface is 1-Lipschitz: corner values bound it at
                    # the other lattice points. Where the bounds already keep |interp - exact| <= tol, the
                    # point cannot cause a split and is only queried if the cell splits anyway.
                    up, down = _lipschitz_bounds(vals, d_inner * h)
                    sure = (up - interp <= tol - margin) & (interp - down <= tol - margin)
                else:
                    sure = np.zeros((n, len(inner)), dtype=bool)
                work = np.flatnonzero(~sure.all(axis=1))
                # Entirely outside (centre further out than the half diagonal): not refined.
                half_diag = h * 0.5 * math.sqrt(3.0)
                if exact.closed:
                    # The centre is half a diagonal from every corner: a corner further out than a whole
                    # diagonal proves it (its centre, unique to the cell, is then never queried).
                    work = work[~(vals[work].max(axis=1) > 2.0 * half_diag + margin)]
                cache.fill(lat, work, np.full(len(work), _LATTICE_CENTRE))
                test = work[~(lat[work, _LATTICE_CENTRE] > half_diag)]
                rows, cols = np.nonzero(~sure[test])
                cache.fill(lat, test[rows], inner[cols])
                err = np.abs(interp[test] - lat[test][:, inner])
                split = test[(err > tol).any(axis=1)]  # NaN (unqueried, certified) compares False
            rows, cols = np.nonzero(np.isnan(lat[split][:, inner]))
            cache.fill(lat, split[rows], inner[cols])
            child[split] = offset + n + 8 * np.arange(len(split))
        los.append(ilo)
        sizes.append(np.full(n, s))
        childs.append(child)
        corner_vals.append(vals)
        max_level = level
        offset += n
        if len(split) == 0:
            break
        # Children in octant order; their corners are the parent's lattice points.
        ilo = (ilo[split, None, :] + _CORNERS[None, :, :] * (s // 2)).reshape(-1, 3)
        vals = lat[split][:, _CHILD_CORNER].reshape(-1, 8)
    lo = np.concatenate(los) / R
    size = np.concatenate(sizes) / R
    child = np.concatenate(childs)
    corners = np.concatenate(corner_vals)
    n_nodes = len(size)
    n_leaves = int((child < 0).sum())
    pad = next_pow2(n_nodes, minimum=NODE_BUCKET) - n_nodes
    lo = np.concatenate([lo, np.zeros((pad, 3))])
    size = np.concatenate([size, np.ones(pad)])
    child = np.concatenate([child, np.full(pad, -1, dtype=np.int64)])
    corners = np.concatenate([corners, np.zeros((pad, 8))])
    counts = np.array([n_nodes, n_leaves, max_level, exact.queries, exact.winding_queries], dtype=np.int64)
    table_level = min(_TABLE_LEVEL, depth)
    table = _lookup_table(lo, size, child, table_level)
    arrays = (lo, size, child, corners, table, counts)
    return DistanceField(*(jnp.asarray(a) for a in arrays), depth=depth, table_level=table_level)


def _lipschitz_bounds(vals: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a 1-Lipschitz function from its values at the 8 corners: (n, 8), (P, 8) -> (n, P) twice.

    ``reach[j, b]`` is the distance from point j to corner b. ``min_b (vals[:, b] + reach[j, b])`` and
    ``max_b (vals[:, b] - reach[j, b])``, one corner at a time: the same values as reducing an (n, P, 8)
    array (min and max do not round), ~4x faster.
    """
    up = vals[:, :1] + reach[None, :, 0]
    down = vals[:, :1] - reach[None, :, 0]
    for b in range(1, vals.shape[1]):
        np.minimum(up, vals[:, b : b + 1] + reach[None, :, b], out=up)
        np.maximum(down, vals[:, b : b + 1] - reach[None, :, b], out=down)
    return up, down


class _LevelCache:
    """Exact values at the lattice points of one octree level, each computed once.

    Keys are integer lattice coordinates (i + (R+1) j + (R+1)^2 k); a query batch is deduplicated and
    looked up before calling the exact distance, and the cell that asked first supplies its corners as
    sign witnesses.
    """

    def __init__(self, exact: SignedDistance, ilo, vals, s: int, R: int, stride):
        self.exact, self.ilo, self.vals, self.s, self.R, self.stride = exact, ilo, vals, s, R, stride
        self.keys = np.zeros(0, dtype=np.int64)
        self.values = np.zeros(0)

    def fill(self, lat: np.ndarray, cells: np.ndarray, idx: np.ndarray) -> None:
        """Set ``lat[cells, idx]`` to the exact value at lattice point ``idx`` of each cell."""
        if len(cells) == 0:
            return
        pts = self.ilo[cells] + _LATTICE[idx] * (self.s // 2)
        keys = pts @ self.stride
        pos = np.searchsorted(self.keys, keys)
        hit = pos < len(self.keys)
        hit[hit] = self.keys[pos[hit]] == keys[hit]
        out = np.empty(len(keys))
        out[hit] = self.values[pos[hit]]
        miss = np.flatnonzero(~hit)
        if len(miss):
            new_keys, first, inv = np.unique(keys[miss], return_index=True, return_inverse=True)
            c = cells[miss[first]]
            witnesses = (self.ilo[c, None, :] + _CORNERS[None] * self.s) / self.R
            v = self.exact(pts[miss[first]] / self.R, witnesses, self.vals[c])
            out[miss] = v[inv.reshape(-1)]
            keys_all = np.concatenate([self.keys, new_keys])
            order = np.argsort(keys_all, kind="stable")
            self.keys, self.values = keys_all[order], np.concatenate([self.values, v])[order]
        lat[cells, idx] = out


def _lookup_table(lo, size, child, level: int) -> np.ndarray:
    """The node reached after ``level`` descent steps for each cell of the uniform 2^level grid."""
    k = 1 << level
    ijk = np.stack(np.meshgrid(*(np.arange(k),) * 3, indexing="ij"), -1).transpose(2, 1, 0, 3).reshape(-1, 3)
    q = (ijk + 0.5) / k
    node = np.zeros(len(q), dtype=np.int64)
    for _ in range(level):
        c = child[node]
        mid = lo[node] + 0.5 * size[node, None]
        node = np.where(c >= 0, c + (q > mid) @ _BITS, node)
    return node
