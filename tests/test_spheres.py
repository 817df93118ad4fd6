"""Medial samples, sphere packing and the sphere graph: brute force, exact shapes, the original's output."""

import dataclasses
import functools
import re

import numpy as np
import pytest
import trimesh
from conftest import require_shared
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from rigjax.graph import Spheres
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.params import default_options
from rigjax.spheres import (
    Discretization,
    _face_grid,
    _min_dot,
    build_graph,
    discretize,
    medial_samples,
    pack_spheres,
)

TOL = default_options().field.tolerance
# Pinocchio's own graph: no bridges between components, nothing dropped (rigjax.spheres.join_parts).
ORIGINAL_SPHERES = dataclasses.replace(
    default_options().spheres, bridge_radius_factor=1.0, bridge_gap=0.0, drop_component_fraction=0.0
)
DEFAULT_REFERENCE = ["test", "cheb", "Model1", "Model8"]
SLOW_REFERENCE = ["Model2", "Model3", "Model4", "Model5", "Model6", "Model7"]


def _mesh(trimesh_mesh):
    return mesh_from_arrays(trimesh_mesh.vertices, trimesh_mesh.faces)


@functools.cache
def _shape(name: str):
    if name == "sphere":
        return _mesh(trimesh.creation.icosphere(subdivisions=4))
    if name == "box":
        return _mesh(trimesh.creation.box(extents=(1.0, 0.6, 0.4)))
    if name == "capsule":
        return _mesh(trimesh.creation.capsule(height=2.0, radius=0.5, count=[32, 32]))
    raise KeyError(name)


@functools.cache
def _shape_disc(name: str) -> Discretization:
    return discretize(_shape(name))


@functools.cache
def _reference_disc(name: str):
    sub = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
    mesh = load_mesh(require_shared("corpus", sub, f"{name}.obj"))
    ref = require_shared("reference", "pinocchio")
    S = np.loadtxt(ref / f"{name}_spheres.txt").reshape(-1, 4)
    E = np.loadtxt(ref / f"{name}_graph_edges.txt", dtype=np.int64).reshape(-1, 2)
    line = next(x for x in (ref / f"{name}_log.txt").read_text().splitlines() if x.startswith("STATS"))
    stats = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}
    return discretize(mesh, spheres=ORIGINAL_SPHERES), S, E, stats


def _components(n, edges):
    A = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(A, directed=False)[0]


# ---- brute force -------------------------------------------------------------------------------------


def _naive_medial(field, tol):
    """The definition, point by point in the field's own terms: every offset located separately."""
    mp = default_options().medial
    lo, size, _, _ = field._np()
    leaf = field.leaf_nodes()
    c = lo[leaf] + 0.5 * size[leaf, None]
    leaf = leaf[_min_dot(field, c, size[leaf] * np.sqrt(3) / 2) <= mp.min_dot]
    pts = []
    for n in leaf:
        k = int(np.floor(size[n] / tol + 1e-9)) + 1
        pts.append(lo[n] + _face_grid(k) * tol)
    P = np.unique(np.concatenate(pts), axis=0)
    d = -field.value(P)
    P, d = P[d > mp.min_depth_factor * tol], d[d > mp.min_depth_factor * tol]
    keep = _min_dot(field, P, tol * mp.offset_factor) <= mp.min_dot
    return P[keep], d[keep]


@pytest.mark.parametrize(
    "name, tol",
    [
        ("capsule", TOL),
        ("sphere", TOL),
        ("capsule", 1 / 256),
        pytest.param("box", TOL, marks=pytest.mark.slow),
    ],
)
def test_medial_samples_brute_force(name, tol):
    # tol = 1/256 puts grid points on cell boundaries in every coordinate (the offset-by-offset path).
    field = _shape_disc(name).field
    med = medial_samples(field, tolerance=tol)
    P, d = _naive_medial(field, tol)
    assert len(med) == len(P) > 0
    order = np.lexsort(P.T)
    mine = np.lexsort(med.centres.T)
    np.testing.assert_allclose(med.centres[mine], P[order], atol=1e-12)
    np.testing.assert_allclose(med.radii[mine], d[order], atol=1e-12)
    assert np.all(np.diff(med.radii) <= 0)


def test_min_dot_in_batches_is_the_same_as_at_once(monkeypatch):
    """The leaves' gradient test runs in batches (memory): each leaf's result is unchanged, bit for bit."""
    field = _shape_disc("capsule").field
    lo, size, _, _ = field._np()
    leaf = field.leaf_nodes()
    centre, rad = lo[leaf] + 0.5 * size[leaf, None], size[leaf] * (0.5 * np.sqrt(3.0))
    monkeypatch.setattr("rigjax.spheres._MIN_DOT_BATCH", len(leaf) + 1)
    whole = _min_dot(field, centre, rad)
    monkeypatch.setattr("rigjax.spheres._MIN_DOT_BATCH", 7)  # not a divisor: a short last batch
    assert len(leaf) > 7 * 3
    assert _min_dot(field, centre, rad).tobytes() == whole.tobytes()


def test_face_grid_has_no_duplicates():
    for n in (1, 2, 3, 11):
        g = _face_grid(n)
        assert len(g) == len(np.unique(g, axis=0)) == 3 * n * n - 3 * n + 1
        assert np.all((g == 0).any(axis=1)) and g.max() == n - 1


def test_pack_spheres_brute_force():
    rng = np.random.default_rng(0)
    r = np.sort(rng.uniform(0.01, 0.1, 1500))[::-1]
    C = rng.uniform(0, 1, (1500, 3))
    samples = Spheres(C, r)
    kept = []
    for i in range(len(r)):
        if all(np.sum((C[i] - C[j]) ** 2) >= r[j] ** 2 for j in kept):
            kept.append(i)
    got = pack_spheres(samples, max_spheres=10_000)
    np.testing.assert_array_equal(got.centres, C[kept])
    # The original's loop stops once it holds more than max_spheres: max_spheres + 1 come back.
    assert len(pack_spheres(samples, max_spheres=5)) == 6
    np.testing.assert_array_equal(pack_spheres(samples, max_spheres=5).radii, r[kept[:6]])


def _naive_graph_edges(spheres, field):
    sp = default_options().spheres
    C, r = spheres.centres, spheres.radii
    n = len(r)
    t = np.linspace(0, 1, sp.graph_samples)
    edges = set()
    for i in range(n):
        for j in range(i + 1, n):
            L = np.linalg.norm(C[i] - C[j])
            if L < r[i] + r[j]:
                edges.add((i, j))
                continue
            m = (C[i] + C[j]) / 2
            if any(np.sum((C[k] - m) ** 2) < (L / 2) ** 2 for k in range(n) if k not in (i, j)):
                continue
            X = C[i] + t[:, None] * (C[j] - C[i])
            if np.all(field.value(X) <= -sp.graph_depth_fraction * min(r[i], r[j])):
                edges.add((i, j))
    return edges


@pytest.mark.parametrize("name", ["test", "capsule"])
def test_graph_brute_force(name):
    disc = _reference_disc(name)[0] if name == "test" else _shape_disc(name)
    spheres = disc.spheres
    g = build_graph(spheres, disc.field)
    assert {tuple(e) for e in g.edges} == _naive_graph_edges(spheres, disc.field)


def test_graph_gabriel_rejects_and_accepts():
    # Three collinear deep spheres far apart: 0-2 has 1 at its midpoint (rejected), 0-1 and 1-2 pass.
    field = _shape_disc("capsule").field
    z = np.array([0.35, 0.5, 0.65])
    C = np.stack([np.full(3, 0.5), np.full(3, 0.5), z], 1)
    g = build_graph(Spheres(C, np.full(3, 0.02)), field)
    assert {tuple(e) for e in g.edges} == {(0, 1), (1, 2)}
    # A segment that leaves the capsule (or gets shallower than half the smaller radius): no edge.
    for y, n_edges in ((0.66, 0), (0.647, 0), (0.6, 1)):
        C2 = np.array([[0.5, 0.5, 0.4], [0.5, y, 0.6]])
        assert len(build_graph(Spheres(C2, np.array([0.01, 0.01])), field).edges) == n_edges


# ---- exact shapes ------------------------------------------------------------------------------------


def test_sphere_medial_is_the_centre():
    mesh, disc = _shape("sphere"), _shape_disc("sphere")
    c = mesh.vertices.mean(0)
    R = np.linalg.norm(mesh.vertices - c, axis=1).max()
    med = disc.medial
    assert 0 < len(med) < 50
    assert np.all(np.linalg.norm(med.centres - c, axis=1) < 4 * TOL)
    assert med.radii[0] == pytest.approx(R, abs=2 * TOL + 3e-3 * R)
    assert len(disc.spheres) == 1 and disc.graph.is_connected()


def test_box_medial_and_spheres():
    mesh, disc = _shape("box"), _shape_disc("box")
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    half = (hi - lo).min() / 2
    assert disc.medial.radii[0] == pytest.approx(half, abs=TOL)
    assert np.all(disc.medial.radii <= half + TOL)
    # Medial points of a box are (near) equidistant from their two nearest faces.
    P = disc.medial.centres
    q = np.sort(np.concatenate([P - lo, hi - P], axis=1), axis=1)
    assert np.quantile(np.abs(q[:, 0] - q[:, 1]), 0.9) < 3 * TOL
    s = disc.spheres
    assert np.all((s.centres > lo) & (s.centres < hi)) and disc.graph.is_connected()


def test_capsule_spheres_on_axis():
    mesh, disc = _shape("capsule"), _shape_disc("capsule")
    c = mesh.vertices.mean(0)
    r = (mesh.vertices[:, 0].max() - mesh.vertices[:, 0].min()) / 2
    half_axis = (mesh.vertices[:, 2].max() - mesh.vertices[:, 2].min()) / 2 - r
    s = disc.spheres
    assert 2 <= len(s) <= 10
    np.testing.assert_allclose(s.centres[:, :2], np.broadcast_to(c[:2], (len(s), 2)), atol=2 * TOL)
    assert np.all(np.abs(s.centres[:, 2] - c[2]) <= half_axis + 2 * TOL)
    np.testing.assert_allclose(s.radii, r, atol=2 * TOL)
    g = disc.graph
    assert g.is_connected()
    lo, hi = np.argmin(s.centres[:, 2]), np.argmax(s.centres[:, 2])
    assert g.dist[lo, hi] == pytest.approx(s.centres[hi, 2] - s.centres[lo, 2], rel=1e-9)


def test_open_mesh_discretizes():
    m = trimesh.creation.icosphere(subdivisions=3)
    mesh = mesh_from_arrays(m.vertices, m.faces[12:])
    assert not mesh.diagnostics["watertight"]
    disc = discretize(mesh)
    c = mesh.vertices.mean(0)
    assert len(disc.spheres) >= 1
    assert np.linalg.norm(disc.spheres.centres[0] - c) < 0.05
    assert disc.spheres.radii[0] == pytest.approx(0.45, abs=0.02)


def test_two_components_discretize():
    a = trimesh.creation.capsule(height=1.0, radius=0.4)
    b = a.copy()
    b.apply_translation([3.0, 0, 0])
    both = trimesh.util.concatenate([a, b])
    mesh = mesh_from_arrays(both.vertices, both.faces)
    disc = discretize(mesh)
    x = disc.spheres.centres[:, 0]
    assert np.any(x < 0.5) and np.any(x > 0.5)  # spheres in both parts
    assert disc.counts["graph_components"] == 2
    assert not disc.graph.is_connected()


def test_discretization_record_and_params():
    disc = _shape_disc("capsule")
    assert set(disc.timings) == {"distfield", "medial", "pack", "graph"}
    assert all(v >= 0 for v in disc.timings.values())
    assert disc.counts["spheres"] == len(disc.spheres) and disc.counts["medial"] == len(disc.medial)
    assert disc.counts["octree_nodes"] == disc.field.stats["nodes"]
    # Each parameter object reaches its stage: a stricter depth factor removes the shallow samples,
    # a smaller sphere cap packs fewer spheres, a coarser field tolerance builds a smaller octree.
    opts = default_options()
    factor = (disc.medial.radii.max() + disc.medial.radii.min()) / 2 / TOL
    deep = discretize(_shape("capsule"), medial=dataclasses.replace(opts.medial, min_depth_factor=factor))
    assert 0 < len(deep.medial) < len(disc.medial) and deep.medial.radii.min() > factor * TOL
    assert len(disc.spheres) > 2
    few = discretize(_shape("capsule"), spheres=dataclasses.replace(opts.spheres, max_spheres=1))
    assert len(few.spheres) == 2 and few.counts["medial"] == disc.counts["medial"]
    coarse = discretize(_shape("capsule"), field=dataclasses.replace(opts.field, tolerance=0.02))
    assert coarse.counts["octree_nodes"] < disc.counts["octree_nodes"]


# ---- the original's output ---------------------------------------------------------------------------


def _compare_reference(name):
    disc, S, E, stats = _reference_disc(name)
    c, r = disc.spheres.centres, disc.spheres.radii
    assert disc.counts["octree_nodes"] == stats["octree_nodes"]
    assert abs(len(disc.medial) - stats["medial"]) <= 0.01 * stats["medial"]
    assert abs(len(c) - len(S)) <= 0.05 * len(S)
    # The 50 largest of the original's spheres: ours has one at the same place, of the same size
    # (ties in radius may swap which of two equal samples is kept, hence "nearly all").
    k = min(50, len(S))
    d = np.linalg.norm(S[:k, None, :3] - c[None], axis=2)
    nn = d.argmin(axis=1)
    ok = (d[np.arange(k), nn] < 0.01) & (np.abs(r[nn] - S[:k, 3]) < 0.005)
    assert ok.mean() >= 0.95
    # Edges, matched through sphere positions.
    match = np.full(len(c), -1)
    dd = np.linalg.norm(c[:, None] - S[None, :, :3], axis=2)
    j = dd.argmin(axis=1)
    exact = dd[np.arange(len(c)), j] < 1e-6
    match[exact] = j[exact]
    assert exact.mean() >= 0.9
    ours = {tuple(sorted(match[e])) for e in disc.graph.edges if (match[e] >= 0).all()}
    both = np.flatnonzero(np.isin(np.arange(len(S)), match[exact]))
    theirs = {tuple(sorted(e)) for e in E if np.isin(e, both).all()}
    assert len(ours & theirs) >= 0.9 * len(ours | theirs)
    assert _components(len(c), disc.graph.edges) == _components(len(S), E)


@pytest.mark.parametrize("name", DEFAULT_REFERENCE)
def test_reference_spheres_and_graph(name):
    _compare_reference(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_REFERENCE)
def test_reference_spheres_and_graph_slow(name):
    _compare_reference(name)
