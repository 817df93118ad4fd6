"""Bone-heat skinning as the released Pinocchio code does it (``attachment.cpp``; notes §1.10).

Bone b is the segment from joint b+1 to its parent. Per vertex, the nearest bones (within a
relative tie of ``tie_factor``) that the vertex can *see* (line of sight through the volume and
a 60° normal cone) get heat ``H_i = k / (1e-8 + dmin)^2``. Then

    (-L + diag(H S)) w_b = H S [b is a visible nearest bone]

with ``L`` the unhalved cotangent Laplacian (cot = a.b / (1e-6 + |a x b|)) and ``S_i`` twice the
1-ring area. One sparse LU factorization serves all bones (a few bones per triangular solve). Weights are
clipped to <= 1, values <= 1e-8 dropped, and each vertex normalised to sum 1.

Everything is in normalized units; the signed distance is negative inside.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any, Protocol

import igl
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ._x64 import float64
from .errors import SkinningError
from .field import SignedDistance
from .geometry import point_segment_distance_jax, point_segment_distances
from .params import SkinParams, default_options

__all__ = [
    "bone_heat",
    "bone_heat_arrays",
    "bone_heat_jax",
    "bone_segments",
    "cotangent_weights",
    "heat_mask",
    "heat_system",
    "line_of_sight",
]

class ScalarField(Protocol):
    """Anything with a numpy ``value(P (N, 3)) -> (N,)`` signed distance (negative inside)."""

    def value(self, P: np.ndarray) -> np.ndarray: ...


def bone_segments(joints: np.ndarray, parents) -> tuple[np.ndarray, np.ndarray]:
    """Bone b = (joint b+1, its parent): ``(heads (B, 3), tails (B, 3))``; validates the tree."""
    J = np.asarray(joints, dtype=np.float64)
    P = np.asarray(parents).astype(np.int64).reshape(-1)
    if J.ndim != 2 or J.shape[1] != 3 or len(J) != len(P) or len(J) < 2:
        raise SkinningError(f"joints must be (J >= 2, 3) with J parents, got {J.shape} and {P.shape}")
    if not np.all(np.isfinite(J)):
        raise SkinningError("joint positions are not finite")
    child = np.arange(1, len(P))
    bad = (P[1:] < 0) | (P[1:] >= len(P)) | (P[1:] == child)
    if bad.any():
        b = int(np.flatnonzero(bad)[0]) + 1
        raise SkinningError(f"joint {b} has invalid parent {int(P[b])} (must be another joint)")
    return J[1:], J[P[1:]]


def _face_geometry(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S (V,) twice the 1-ring area, n (V, 3) normalized sum of unit face normals)``."""
    cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    dbl = np.linalg.norm(cr, axis=1)
    S = np.bincount(F.ravel(), np.repeat(dbl, 3), minlength=len(V))
    nf = cr / np.where(dbl > 0, dbl, 1.0)[:, None]
    n = np.stack([np.bincount(F.ravel(), np.repeat(nf[:, k], 3), minlength=len(V)) for k in range(3)], 1)
    ln = np.linalg.norm(n, axis=1)
    return S, n / np.where(ln > 0, ln, 1.0)[:, None]


def cotangent_weights(V: np.ndarray, F: np.ndarray, eps: float = 1e-6) -> sp.csr_matrix:
    """Symmetric (V, V) edge weights ``W_ij = cot a + cot b`` (not halved), cot = a.b / (eps + |a x b|).

    Why not ``igl.cotmatrix``: libigl returns ``(cot a + cot b) / 2`` with exact cotangents. The
    original regularises each cotangent by ``1e-6`` in the denominator ``|a x b|`` (twice the
    triangle area), and in normalized units a 13k-vertex mesh has ``|a x b| ~ 1e-5``, so that
    regularisation shifts the weights by several percent; rescaling libigl by 2 cannot reproduce
    it. With ``eps = 0`` this equals ``-2 * offdiag(igl.cotmatrix)`` (checked in the tests).
    """
    rows, cols, vals = [], [], []
    for c in range(3):
        o, i, j = F[:, c], F[:, (c + 1) % 3], F[:, (c + 2) % 3]
        a, b = V[i] - V[o], V[j] - V[o]
        cot = np.einsum("nk,nk->n", a, b) / (eps + np.linalg.norm(np.cross(a, b), axis=1))
        rows += [i, j]
        cols += [j, i]
        vals += [cot, cot]
    n = len(V)
    return sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()


def heat_system(V: np.ndarray, F: np.ndarray, HS: np.ndarray, cot_eps: float = 1e-6) -> sp.csc_matrix:
    """The heat matrix ``A = -L + diag(HS)``: ``A_ii = sum_j W_ij + HS_i``, ``A_ij = -W_ij`` (csc).

    ``HS`` (V,) is ``H_i * (area_eps + S_i)``, the heat times twice the 1-ring area.
    """
    W = cotangent_weights(V, F, cot_eps)
    d = np.asarray(W.sum(axis=1)).ravel() + HS
    return (sp.diags(d) - W).tocsc()


def line_of_sight(
    field: ScalarField,
    starts: np.ndarray,
    ends: np.ndarray,
    tolerance: float = 0.002,
    steps: int = 100,
    lipschitz_skip: bool = False,
    start_values: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Pinocchio's ``canSee`` for a batch of segments: ``(visible (N,) bool, field calls)``.

    Sample k = 1, 2, ... is ``start + k (end - start) / steps``; ``left`` starts at the segment
    length and drops by length/steps per sample; the walk goes on while ``left >= 0`` (100 or 101
    samples, as the float rounding of ``left`` falls).
    It fails where the field exceeds ``tolerance`` (outside) and succeeds early where
    ``field(sample) + field(end) + left <= tolerance``. All walks advance together.

    ``lipschitz_skip=False``: every sample is evaluated, a block of 1, 2, 4, ... samples per walk
    per field call. ``True`` (only for an exact, 1-Lipschitz distance): from a sample with value
    ``s``, the next ``floor((tolerance - s) / step)`` samples cannot exceed ``tolerance`` and are
    skipped; likewise the samples within ``(tolerance - field(end)) / step`` of the end, and, with
    ``start_values`` (the field at the starts, 0 for mesh vertices), those near the start. The
    early-success rule is itself a Lipschitz certificate that no later sample exceeds the tolerance,
    so for an exact distance both modes give the same answer (checked in the tests).
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    ends = np.asarray(ends, dtype=np.float64).reshape(-1, 3)
    N = len(starts)
    visible = np.ones(N, bool)
    if N == 0:
        return visible, 0
    diff = (ends - starts) / steps
    length = np.linalg.norm(ends - starts, axis=1)
    inc = length / steps
    # ``left`` as the original accumulates it (length, then -= step, sequentially in float64), for
    # k = 1 .. steps + 1; whether sample steps + 1 (one step past the end) is taken depends on its
    # rounding, so it is reproduced rather than computed as length - (k - 1) * step.
    left_tab = np.cumsum(np.concatenate([length[:, None], np.repeat(-inc[:, None], steps, 1)], 1), axis=1)
    n_samples = np.where(left_tab[:, -1] >= 0, steps + 1, steps)
    at_end = np.asarray(field.value(ends), dtype=np.float64)
    calls = 1
    k = np.ones(N, np.int64)  # next sample index of each walk
    stop = n_samples + 1  # a walk is done (visible) once k reaches this
    if lipschitz_skip:

        def safe_run(value):  # how many samples after one with this value cannot fail
            with np.errstate(divide="ignore", invalid="ignore"):
                m = np.floor((tolerance - value) / inc * (1.0 - 1e-9))
            return np.clip(np.nan_to_num(m, nan=-1.0, posinf=steps + 1), -1, steps + 1).astype(np.int64)

        if start_values is not None:
            k = np.maximum(1, 1 + safe_run(np.asarray(start_values, dtype=np.float64).reshape(N)))
        m_end = safe_run(at_end)  # samples steps - m_end .. steps (+1 if m_end >= 1) are safe
        end_ok = (m_end >= 1) | ((m_end == 0) & (n_samples == steps))
        stop = np.where(end_ok, np.minimum(stop, steps - m_end), stop)
    active = np.flatnonzero(k < stop)
    block = 1
    while active.size:
        ks = k[active, None] + np.arange(block)[None]  # (n, block)
        valid = ks <= n_samples[active, None]  # i.e. left >= 0
        left = np.take_along_axis(left_tab[active], np.minimum(ks, steps + 1) - 1, axis=1)
        cur = starts[active, None] + ks[..., None] * diff[active, None]
        s = np.asarray(field.value(cur.reshape(-1, 3)), dtype=np.float64).reshape(ks.shape)
        calls += 1
        fail = valid & ~(s <= tolerance)  # a NaN counts as outside
        done = valid & (fail | (s + at_end[active, None] + left <= tolerance))
        hit = done.any(axis=1)
        first = done.argmax(axis=1)
        rows = np.arange(len(active))
        visible[active[hit & fail[rows, first]]] = False
        if lipschitz_skip:
            with np.errstate(divide="ignore", invalid="ignore"):
                m = np.floor((tolerance - s[:, 0]) / inc[active] * (1.0 - 1e-9))
            m = np.clip(np.nan_to_num(m, nan=0.0, posinf=steps + 1), 0, steps + 1)
            k[active] += 1 + m.astype(np.int64)
        else:
            k[active] += block
            block = min(2 * block, steps + 1)
        active = active[~hit & (k[active] < stop[active])]
    return visible, calls


def bone_heat(
    mesh, joints: np.ndarray, parents, *, field: ScalarField | None = None, params: SkinParams | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """Bone-heat weights of a :class:`~rigjax.mesh.Mesh`.

    Parameters
    ----------
    mesh : Mesh, vertices (V, 3) normalized, faces (F, 3).
    joints : (J, 3) float, joint positions in normalized units.
    parents : (J,) int, parent of each joint (-1 for the root).
    field : optional object with numpy ``value(P (N, 3)) -> (N,)`` signed distance (negative
        inside), e.g. :class:`rigjax.field.DistanceField`; default: the exact
        :class:`rigjax.field.SignedDistance`.
    params : SkinParams, default ``default_options().skin``.

    Returns
    -------
    weights : (V, J-1) float64, >= 0, rows sum to 1; column b is bone (joint b+1, parent).
    report : dict, seconds per phase and counts (see :func:`bone_heat_arrays`).
    """
    return bone_heat_arrays(mesh.vertices, mesh.faces, joints, parents, field=field, params=params)


def bone_heat_arrays(
    V: np.ndarray,
    F: np.ndarray,
    joints: np.ndarray,
    parents,
    *,
    field: ScalarField | None = None,
    params: SkinParams | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Bone-heat weights for raw arrays ``V (V, 3)`` normalized, ``F (F, 3)`` int.

    See :func:`bone_heat`. ``report`` holds ``seconds`` (distance, visibility, assembly, factor,
    solve, post, total) and counts: ``vertices``, ``bones``, ``walks`` (line-of-sight tests),
    ``cone_rejected``, ``field_calls``, ``no_visible_bone`` (vertices none of whose nearest bones is
    visible, so H = 0), ``fallback_components`` / ``fallback_vertices`` (connected pieces with no
    heat anywhere; they take heat from their nearest bones regardless of visibility), and
    ``zero_rows`` (vertices whose weights all fell below ``min_weight``; they get their nearest bone).
    """
    p = default_options().skin if params is None else params
    t0 = time.perf_counter()
    say = _progress(len(V), p)
    if p.decimate_vertices and len(V) > p.decimate_vertices:
        coarse = _coarse_bone_heat(V, F, joints, parents, field, p, say)
        if coarse is not None:
            coarse[1]["seconds"]["total"] = time.perf_counter() - t0
            return coarse
    V, F, hot, d, S, report = _heat_mask(V, F, joints, parents, field, p, say)
    sec = report["seconds"]

    t = time.perf_counter()
    dmin = d.min(axis=1)
    HS = hot.sum(axis=1) * p.heat_weight / (p.distance_epsilon + dmin) ** 2 * (p.area_epsilon + S)
    A = heat_system(V, F, HS, p.cot_epsilon)
    rhs = np.where(hot, HS[:, None], 0.0)
    sec["assembly"] = time.perf_counter() - t

    t = time.perf_counter()
    lu = _factor(A)
    sec["factor"] = time.perf_counter() - t
    say(f"factored the {len(V)}-vertex heat system in {sec['factor']:.1f} s")
    t = time.perf_counter()
    # A few bones per triangular solve: SuperLU is ~2x faster this way than with every bone at once.
    B, step = rhs.shape[1], int(p.solve_bones)
    w = np.empty_like(rhs)
    for b in range(0, B, step):
        w[:, b : b + step] = lu.solve(np.ascontiguousarray(rhs[:, b : b + step]))
        say(f"solved bones {min(b + step, B)}/{B} ({time.perf_counter() - t:.1f} s)")
    sec["solve"] = time.perf_counter() - t

    t = time.perf_counter()
    w = np.where(np.isfinite(w), w, 0.0)
    w = np.minimum(w, p.max_weight)
    w = np.where(w > p.min_weight, w, 0.0)
    tot = w.sum(axis=1)
    zero = tot <= 0
    if zero.any():
        w[zero] = 0.0
        w[zero, d[zero].argmin(axis=1)] = 1.0
        tot = w.sum(axis=1)
    w = w / tot[:, None]
    sec["post"] = time.perf_counter() - t
    sec["total"] = time.perf_counter() - t0
    report["zero_rows"] = int(zero.sum())
    return w, report


def _coarse_bone_heat(V, F, joints, parents, field, p: SkinParams, say):
    """Bone heat of a decimated copy of the mesh (``p.decimate_faces`` faces, libigl's edge
    collapse), carried to every vertex by the barycentric coordinates of its closest point on the
    copy; the lines of sight still go through ``field`` (default: the exact distance to the full
    mesh). None (solve the full mesh) when the mesh is not edge-manifold, which the collapse needs.
    The cost in accuracy is measured in ``benchmarks/bench_big_mesh.py --decimation-error``."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F).astype(np.int64)
    if len(F) <= p.decimate_faces or F.ndim != 2 or F.shape[1:] != (3,) or F.min() < 0 or F.max() >= len(V):
        return None
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    if np.unique(e[:, 0] * len(V) + e[:, 1], return_counts=True)[1].max() > 2:
        return None
    t = time.perf_counter()
    Fi = np.asfortranarray(F.astype(np.int32))
    U, G, _, _ = igl.decimate(np.asfortranarray(V), Fi, int(p.decimate_faces))
    U, G = np.ascontiguousarray(U, dtype=np.float64), np.ascontiguousarray(G, dtype=np.int64)
    t_dec = time.perf_counter() - t
    say(f"solving on a decimated copy: {len(V)} -> {len(U)} vertices in {t_dec:.1f} s")
    if field is None:
        try:
            field = SignedDistance(V, F, p.sign_type)
        except ValueError as err:
            raise SkinningError(str(err)) from None
    full = dataclasses.replace(p, decimate_vertices=0)
    Wc, report = bone_heat_arrays(U, G, joints, parents, field=field, params=full)
    t = time.perf_counter()
    _, face, closest = igl.point_mesh_squared_distance(V, U, G)
    T = G[face]
    bc = np.asarray(igl.barycentric_coordinates(closest, U[T[:, 0]], U[T[:, 1]], U[T[:, 2]]))
    bc = np.clip(bc, 0.0, None)
    tot = bc.sum(axis=1, keepdims=True)
    bc = np.where(tot > 0, bc / np.where(tot > 0, tot, 1.0), 1.0 / 3.0)
    w = np.einsum("nk,nkb->nb", bc, Wc[T])
    w = np.where(w > p.min_weight, w, 0.0)
    w = w / w.sum(axis=1, keepdims=True)  # each row blends rows that sum to 1: never all zero
    report["seconds"].update(decimate=t_dec, transfer=time.perf_counter() - t)
    report["decimated"] = {"vertices": int(len(U)), "faces": int(len(G))}
    report["vertices"] = int(len(V))
    return w, report


def heat_mask(
    V: np.ndarray,
    F: np.ndarray,
    joints: np.ndarray,
    parents,
    *,
    field: ScalarField | None = None,
    params: SkinParams | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Which bones heat each vertex: ``(hot (V, B) bool, report)``.

    ``hot[i, b]``: bone b is one of vertex i's nearest bones (within ``tie_factor``) and visible
    from it, or, for a connected piece where no vertex sees any bone, one of its nearest bones. The
    heat of vertex i is ``hot[i].sum() * heat_weight / (1e-8 + dmin_i)^2``. This is the discrete,
    non-differentiable part of bone heat; :func:`bone_heat_jax` takes it as given.
    """
    p = default_options().skin if params is None else params
    _, _, hot, _, _, report = _heat_mask(V, F, joints, parents, field, p, _progress(len(V), p))
    return hot, report


def _quiet(msg: str) -> None:
    pass


def _progress(n_vertices: int, p: SkinParams):
    """A ``say(msg)`` that writes ``[rigjax] attach: msg`` to stderr for meshes of at least
    ``p.progress_vertices`` vertices (0: never), else does nothing."""
    if not p.progress_vertices or n_vertices < p.progress_vertices:
        return _quiet

    def say(msg: str) -> None:
        print(f"[rigjax] attach: {msg}", file=sys.stderr, flush=True)

    return say


def _heat_mask(V, F, joints, parents, field, p, say=_quiet):
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F).astype(np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0 or not np.all(np.isfinite(V)):
        raise SkinningError(f"vertices must be a finite (V, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.min() < 0 or F.max() >= len(V):
        raise SkinningError(f"faces must be (F, 3) indices into {len(V)} vertices")
    heads, tails = bone_segments(joints, parents)
    n, B = len(V), len(heads)
    sec: dict[str, float] = {}
    t = time.perf_counter()

    # Nearest bones (ties within tie_factor share the heat).
    d = point_segment_distances(V, heads, tails)
    dmin = d.min(axis=1)
    tied = d <= p.tie_factor * dmin[:, None]
    S, normals = _face_geometry(V, F)
    sec["distance"] = time.perf_counter() - t

    # Visibility of each tied bone: the normal cone first (cheap), then the line of sight.
    # Only tied bones are tested: the original also tests bones within 1.0001 dmin, but only the
    # tied ones (1.00001) receive heat, so the extra tests cannot change the weights.
    t = time.perf_counter()
    vi, bi = np.nonzero(tied)
    proj = _closest_points(V[vi], heads[bi], tails[bi])  # on the tied bones
    off = V[vi] - proj
    ln = np.linalg.norm(off, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cone = np.einsum("nk,nk->n", off / ln[:, None], normals[vi]) > p.cone_dot
    exact = field is None
    if exact:
        try:
            field = SignedDistance(V, F, p.sign_type)
        except ValueError as e:
            raise SkinningError(str(e)) from None
    walks = np.flatnonzero(cone)
    sight = np.zeros(len(walks), bool)
    calls = 0
    # The walks are independent: a bounded number at once bounds the memory (the walk keeps
    # ~(visibility_steps + 1) floats per walk) and changes no answer.
    for k in range(0, len(walks), int(p.walk_chunk)):
        w = walks[k : k + int(p.walk_chunk)]
        sight[k : k + len(w)], c = line_of_sight(
            field,
            V[vi[w]],
            proj[w],
            p.visibility_tolerance,
            int(p.visibility_steps),
            lipschitz_skip=bool(p.lipschitz_skip) and exact,
            start_values=np.zeros(len(w)),  # the walks start at mesh vertices: distance 0
        )
        calls += c
        if len(walks) > p.walk_chunk:
            say(f"lines of sight {k + len(w)}/{len(walks)} ({time.perf_counter() - t:.1f} s)")
    vis = np.zeros(len(vi), bool)
    vis[walks[sight]] = True
    hot = np.zeros((n, B), bool)
    hot[vi[vis], bi[vis]] = True
    no_visible = ~hot.any(axis=1)
    # Connected pieces with no heat anywhere would make A singular: heat their nearest bones.
    adj = sp.coo_matrix((np.ones(3 * len(F)), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(n, n))
    n_comp, comp = connected_components(adj, directed=False)
    cold = np.bincount(comp, hot.any(axis=1), minlength=n_comp)[comp] == 0
    hot[cold] = tied[cold]
    sec["visibility"] = time.perf_counter() - t
    say(f"{int(cone.sum())} lines of sight to the nearest bones in {sec['visibility']:.1f} s")

    report: dict[str, Any] = {
        "seconds": sec,
        "vertices": int(n),
        "bones": int(B),
        "walks": int(cone.sum()),
        "cone_rejected": int((~cone).sum()),
        "field_calls": int(calls),
        "no_visible_bone": int(no_visible.sum()),
        "components": int(n_comp),
        "fallback_components": int(len(np.unique(comp[cold]))),
        "fallback_vertices": int(cold.sum()),
    }
    if isinstance(field, SignedDistance):
        report["field_evaluations"] = int(field.queries)
    return V, F, hot, d, S, report


def _closest_points(X: np.ndarray, heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """(N, 3) closest point of segment ``heads[n]``-``tails[n]`` (N, 3) to ``X[n]`` (N, 3)."""
    AC = tails - heads
    L2 = np.einsum("nk,nk->n", AC, AC)
    t = np.einsum("nk,nk->n", X - heads, AC) / np.where(L2 > 0, L2, 1.0)
    return heads + np.clip(t, 0.0, 1.0)[:, None] * AC


def _factor(A: sp.csc_matrix):
    try:
        # A is symmetric (positive definite once every piece has heat): diagonal pivots (SuperLU's
        # symmetric mode) make this a Cholesky in effect, ~100x faster than partial pivoting. COLAMD
        # rather than SuperLU's minimum degree on A + A^T: a little more fill, but factoring with
        # that took 15 s at 59k vertices (COLAMD: 1.2 s) and minutes at 235k.
        return spla.splu(
            A, permc_spec="COLAMD", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
    except RuntimeError as e:
        raise SkinningError(f"bone-heat system could not be factored ({e})") from None


@float64
def bone_heat_jax(
    V: np.ndarray, F: np.ndarray, joints, parents, hot: np.ndarray, *, params: SkinParams | None = None
):
    """Bone-heat weights as a JAX function of the joints, with the heat mask held fixed.

    Parameters
    ----------
    V : (V, 3), F : (F, 3) numpy, the mesh (normalized units; not differentiated).
    joints : (J, 3) JAX or numpy array, normalized units; differentiable (``jax.grad``, ``jvp``).
    parents : (J,) int.
    hot : (V, J-1) bool from :func:`heat_mask` (visibility is discrete, so it is not differentiated).
    params : SkinParams, default ``default_options().skin``.

    Returns
    -------
    (V, J-1) JAX float64 weights, equal to :func:`bone_heat_arrays` for the same mask.

    The solve runs on the host (``jax.pure_callback``, SuperLU as in :func:`bone_heat_arrays`) with a
    ``custom_vjp``: for ``A(h) w_b = h chi_b`` with ``A = -L + diag(h)``, the cotangent of ``h`` is
    ``sum_b lambda_b (chi_b - w_b)`` with ``lambda = A^-1 g`` (A is symmetric: the same factor).
    Only reverse mode is defined.
    """
    p = default_options().skin if params is None else params
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F).astype(np.int64)
    P = np.asarray(parents).astype(np.int64).reshape(-1)
    bone_segments(np.zeros((len(P), 3)), P)  # validates the tree
    chi = np.asarray(hot, dtype=np.float64)
    n, B = chi.shape
    if n != len(V) or B != len(P) - 1:
        raise SkinningError(f"hot must be ({len(V)}, {len(P) - 1}), got {chi.shape}")
    S, _ = _face_geometry(V, F)
    K = heat_system(V, F, np.zeros(n), p.cot_epsilon)  # -L
    cache: dict[bytes, Any] = {}

    def factor(h):
        key = np.asarray(h, dtype=np.float64).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _factor((K + sp.diags(np.asarray(h, dtype=np.float64))).tocsc())
        return cache[key]

    shape = jax.ShapeDtypeStruct((n, B), jnp.float64)

    @jax.custom_vjp
    def solve(h):
        return jax.pure_callback(lambda h: factor(h).solve(chi * np.asarray(h)[:, None]), shape, h)

    def solve_fwd(h):
        w = solve(h)
        return w, (h, w)

    def solve_bwd(res, g):
        h, w = res
        lam = jax.pure_callback(lambda h, g: factor(h).solve(np.asarray(g, dtype=np.float64)), shape, h, g)
        return (jnp.sum(lam * (chi - w), axis=1),)

    solve.defvjp(solve_fwd, solve_bwd)

    J = jnp.asarray(joints, dtype=jnp.float64)
    d = point_segment_distance_jax(jnp.asarray(V), J[1:], J[P[1:]]).T  # (V, B)
    dmin = jnp.min(d, axis=1)
    HS = chi.sum(axis=1) * p.heat_weight / (p.distance_epsilon + dmin) ** 2 * (p.area_epsilon + S)
    w = solve(HS)
    w = jnp.minimum(w, p.max_weight)
    w = jnp.where(w > p.min_weight, w, 0.0)
    tot = jnp.sum(w, axis=1, keepdims=True)
    nearest = jax.nn.one_hot(jnp.argmin(d, axis=1), B, dtype=jnp.float64)
    return jnp.where(tot > 0, w / jnp.where(tot > 0, tot, 1.0), nearest)
