"""The octree distance field: exact distances, the split rule, the reference octrees, the JAX lookup."""

import dataclasses
import functools
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from conftest import require_shared

import rigjax.field as fieldmod
from rigjax.field import (
    DistanceField,
    SignedDistance,
    build_distance_field,
    field_gradient,
    field_value,
)
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.params import default_options

TOL = default_options().field.tolerance


def exact_signed_distance(V, F, P):
    return SignedDistance(V, F)(P)


def _reference_stats(name: str) -> dict:
    log = require_shared("reference", "pinocchio", f"{name}_log.txt").read_text()
    line = next(x for x in log.splitlines() if x.startswith("STATS"))
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}


def _corpus_path(name: str):
    sub = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
    return require_shared("corpus", sub, f"{name}.obj")


@functools.cache
def _reference_field(name: str):
    mesh = load_mesh(_corpus_path(name))
    return mesh, build_distance_field(mesh)


@functools.cache
def _sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    return mesh_from_arrays(m.vertices, m.faces)


@functools.cache
def _box():
    m = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    return mesh_from_arrays(m.vertices, m.faces)


def _box_sdf(P, lo, hi):
    """Analytic signed distance to an axis-aligned box (negative inside)."""
    c, h = (lo + hi) / 2, (hi - lo) / 2
    q = np.abs(P - c) - h
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(axis=1), 0)
    return outside + inside


def test_exact_distance_box_analytic():
    mesh = _box()
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    P = np.random.default_rng(0).uniform(0, 1, (4000, 3))
    np.testing.assert_allclose(
        exact_signed_distance(mesh.vertices, mesh.faces, P), _box_sdf(P, lo, hi), atol=1e-9
    )


def test_exact_distance_sign_witnesses_agree_with_winding_number():
    # Sign inherited from witness points must equal the winding-number sign (closed mesh).
    mesh = _sphere()
    rng = np.random.default_rng(1)
    P = rng.uniform(0.02, 0.98, (3000, 3))
    W = P[:, None, :] + rng.normal(0, 0.02, (3000, 4, 3))
    plain = SignedDistance(mesh.vertices, mesh.faces)
    wv = plain(W.reshape(-1, 3)).reshape(3000, 4)
    witnessed = SignedDistance(mesh.vertices, mesh.faces)
    np.testing.assert_allclose(witnessed(P, W, wv), plain(P), atol=0)
    assert witnessed.winding_queries < len(P)  # the witnesses did decide some signs


def test_sphere_field_accuracy():
    mesh = _sphere()
    f = build_distance_field(mesh)
    st = f.stats
    assert st["leaves"] == len(f.leaves()[0]) and st["nodes"] == 1 + 8 * (st["nodes"] - st["leaves"])
    assert (st["nodes"] - 1) % 8 == 0 and 2 <= st["max_level"] <= default_options().field.max_depth
    assert len(f.size) & (len(f.size) - 1) == 0  # padded to a power of two
    c = mesh.vertices.mean(0)
    R = np.linalg.norm(mesh.vertices - c, axis=1).max()
    rng = np.random.default_rng(2)
    P = c + rng.uniform(-1, 1, (5000, 3)) * (R * 1.05)
    exact = exact_signed_distance(mesh.vertices, mesh.faces, P)
    v = f.value(P)
    inside = exact < 0
    assert np.abs(v - exact)[inside].max() < 2 * TOL
    # The analytic sphere distance agrees up to the tessellation (icosphere level 4 is within 0.3% R).
    np.testing.assert_allclose(
        v[inside], (np.linalg.norm(P - c, axis=1) - R)[inside], atol=2 * TOL + 3e-3 * R
    )
    assert f.value(c[None])[0] == pytest.approx(-R, abs=2 * TOL + 3e-3 * R)


def test_box_field_accuracy_and_gradient():
    mesh = _box()
    f = build_distance_field(mesh)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    rng = np.random.default_rng(3)
    P = rng.uniform(lo, hi, (5000, 3))
    np.testing.assert_allclose(f.value(P), _box_sdf(P, lo, hi), atol=2 * TOL)
    # Gradient: matches central differences of the interpolant away from cell faces.
    h = 1e-7
    g = f.gradient(P)
    fd = np.stack([(f.value(P + h * e) - f.value(P - h * e)) / (2 * h) for e in np.eye(3)], 1)
    assert np.median(np.abs(g - fd)) < 1e-6
    # Near the middle of the +x face region, the gradient points along +x.
    q = np.array([[hi[0] - 0.02, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2]])
    np.testing.assert_allclose(f.gradient(q)[0] / np.linalg.norm(f.gradient(q)[0]), [1, 0, 0], atol=0.05)


def test_locate_brute_force():
    """Each point's leaf, against every leaf's box: lo < q <= lo + size per axis (split planes go down)."""
    _, f = _reference_field("test")
    lo, size, child, _ = f._np()
    n = f.stats["nodes"]
    leaf = np.flatnonzero(child[:n] < 0)
    rng = np.random.default_rng(7)
    q = rng.uniform(0, 1, (600, 3))
    R = 1 << f.depth
    q[:300] = np.round(q[:300] * R) / R  # on the finest lattice: on many split planes at once
    q[:20, 0] = 0.0  # the box's low faces belong to the first cell
    got = f.locate(q)
    l, s = lo[leaf][None], size[leaf][None, :, None]
    inside = ((q[:, None] > l) | ((q[:, None] == 0) & (l == 0))) & (q[:, None] <= l + s)
    inside = inside.all(axis=2)
    assert (inside.sum(axis=1) == 1).all()
    np.testing.assert_array_equal(got, leaf[inside.argmax(axis=1)])


def test_lipschitz_bounds_equal_the_reduction():
    rng = np.random.default_rng(8)
    vals = rng.normal(0, 0.05, (500, 8))
    reach = rng.uniform(0, 0.02, (19, 8))
    up, down = fieldmod._lipschitz_bounds(vals, reach)
    assert up.tobytes() == (vals[:, None, :] + reach[None]).min(axis=2).tobytes()
    assert down.tobytes() == (vals[:, None, :] - reach[None]).max(axis=2).tobytes()


def test_split_rule_brute_force():
    """Every leaf passes the 19-point test (or is outside / at max depth); every parent fails it."""
    mesh = _box()
    f = build_distance_field(mesh)
    lo, size, child, corners = f._np()
    n = f.stats["nodes"]
    lat = fieldmod._LATTICE / 2.0
    P = lo[:n, None, :] + lat[None] * size[:n, None, None]  # (n, 27, 3)
    exact = exact_signed_distance(mesh.vertices, mesh.faces, P.reshape(-1, 3)).reshape(n, 27)
    interp = corners[:n] @ fieldmod._LATTICE_WEIGHTS.T
    np.testing.assert_allclose(
        interp[:, fieldmod._LATTICE_CORNER], exact[:, fieldmod._LATTICE_CORNER], atol=1e-12
    )
    err = np.abs(interp - exact)[:, fieldmod._LATTICE_INNER].max(axis=1)
    outside = exact[:, fieldmod._LATTICE_CENTRE] > size[:n] * np.sqrt(3) / 2
    level = np.round(np.log2(1 / size[:n])).astype(int)
    parent = child[:n] >= 0
    assert parent[0]
    assert np.all(err[parent & (level > 0)] > TOL)
    assert not np.any(outside[parent & (level > 0)])
    leaf = ~parent
    assert np.all((err[leaf] <= TOL) | outside[leaf] | (level[leaf] == f.depth))


def test_certified_build_equals_full_build(monkeypatch):
    """The Lipschitz shortcut (closed meshes) gives exactly the tree of querying every point."""
    mesh, f = _reference_field("test")
    monkeypatch.setattr(fieldmod, "_is_closed", lambda F: False)
    g = build_distance_field(mesh)
    assert g.stats["nodes"] == f.stats["nodes"]
    assert g.stats["exact_queries"] > f.stats["exact_queries"]
    for a, b in zip((f.lo, f.size, f.child, f.corners), (g.lo, g.size, g.child, g.corners)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("name", ["test", "Model1"])
def test_reference_octree(name):
    mesh, f = _reference_field(name)
    ref = _reference_stats(name)
    assert f.stats["nodes"] == ref["octree_nodes"]
    assert f.stats["max_level"] == ref["octree_maxlevel"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cheb", "Model2", "Model5"])
def test_reference_octree_slow(name):
    test_reference_octree(name)


@pytest.mark.parametrize("name", ["test", "Model1"])
def test_reference_accuracy_near_medial(name):
    from rigjax.spheres import medial_samples

    mesh, f = _reference_field(name)
    med = medial_samples(f)
    rng = np.random.default_rng(4)
    P = med.centres[rng.integers(0, len(med), 3000)] + rng.normal(0, 0.01, (3000, 3))
    exact = exact_signed_distance(mesh.vertices, mesh.faces, P)
    err = np.abs(f.value(P) - exact)[exact < 0]
    assert len(err) > 2000
    assert np.quantile(err, 0.99) < TOL and err.max() < 2 * TOL


def test_jax_lookup_matches_numpy_and_differentiates():
    _, f = _reference_field("test")
    rng = np.random.default_rng(5)
    P = rng.uniform(-0.3, 1.3, (2000, 3))  # includes points outside the unit cube
    v = np.asarray(field_value(f, P))
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v, f.value(P), atol=1e-12)
    g = np.asarray(field_gradient(f, P))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, f.gradient(P), atol=1e-9)
    out = np.any((P < 0) | (P > 1), axis=1)
    gap = np.linalg.norm(P - np.clip(P, 0, 1), axis=1)
    assert np.all(v[out] >= gap[out] - 1e-12) and np.all(v[out] > 0)
    # jax.grad inside jit, batched shapes.
    x = jnp.asarray(P[:12].reshape(3, 4, 3))
    gj = jax.jit(jax.grad(lambda y: jnp.sum(f.sdf(y) ** 2)))(x)
    np.testing.assert_allclose(
        np.asarray(gj), 2 * v[:12, None].reshape(3, 4, 1) * g[:12].reshape(3, 4, 3), atol=1e-9
    )


def test_jit_compiles_per_bucket_not_per_mesh():
    @eqx.filter_jit
    def f(field: DistanceField, x):
        return field.sdf(x)

    meshes = [_sphere(), mesh_from_arrays(*_scaled_sphere(1.2))]
    fields = [build_distance_field(m) for m in meshes]
    assert fields[0].stats["nodes"] != fields[1].stats["nodes"]
    assert len(fields[0].size) == len(fields[1].size)
    x = jnp.zeros((5, 3)) + 0.5
    for fld in fields:
        f(fld, x)
    assert f._cached._cache_size() == 1


def _scaled_sphere(sz):
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    V = m.vertices * [sz, 1.0, 1.0]
    return V, m.faces


def test_open_and_two_component_meshes():
    m = trimesh.creation.icosphere(subdivisions=3)
    open_mesh = mesh_from_arrays(m.vertices, m.faces[10:])  # a few faces removed
    f = build_distance_field(open_mesh)
    c = open_mesh.vertices.mean(0)
    assert f.value(c[None])[0] < -0.3
    assert f.value(np.array([[0.01, 0.01, 0.01]]))[0] > 0
    a = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    b = a.copy()
    b.apply_translation([3.0, 0, 0])
    both = trimesh.util.concatenate([a, b])
    mesh = mesh_from_arrays(both.vertices, both.faces)
    f = build_distance_field(mesh)
    centres = np.array([mesh.vertices[: len(a.vertices)].mean(0), mesh.vertices[len(a.vertices) :].mean(0)])
    v = f.value(centres)
    assert np.all(v < -0.1)
    assert f.value(centres.mean(0)[None])[0] > 0


def test_field_params_change_the_octree():
    """A coarser tolerance or a shallower depth in FieldParams gives a smaller tree; the keyword
    overrides win over the params object."""
    mesh = _sphere()
    base = default_options().field
    fine = build_distance_field(mesh, params=base).stats
    coarse = build_distance_field(mesh, params=dataclasses.replace(base, tolerance=0.02)).stats
    shallow = build_distance_field(mesh, params=dataclasses.replace(base, max_depth=4)).stats
    assert coarse["nodes"] < fine["nodes"]
    assert shallow["max_level"] == 4 < fine["max_level"]
    coarse_params = dataclasses.replace(base, tolerance=0.02)
    overridden = build_distance_field(mesh, tolerance=base.tolerance, params=coarse_params)
    assert overridden.stats["nodes"] == fine["nodes"]


def test_signed_distance_sign_types_agree_off_the_surface():
    mesh = _sphere()
    P = np.random.default_rng(5).uniform(0, 1, (500, 3))
    vals = {t: SignedDistance(mesh.vertices, mesh.faces, t).value(P) for t in SignedDistance.SIGN_TYPES}
    exact = vals["winding_number"]
    assert np.any(exact < 0) and np.any(exact > 0)
    for t, v in vals.items():
        np.testing.assert_allclose(v, exact, atol=1e-12, err_msg=t)
    with pytest.raises(ValueError, match="sign_type"):
        SignedDistance(mesh.vertices, mesh.faces, "parity")


def test_field_functions_are_float64_without_global_x64():
    f = build_distance_field(_sphere())
    with jax.enable_x64(False):
        v = field_value(f, np.full((2, 3), 0.5))
        g = field_gradient(f, np.full((2, 3), 0.5))
    assert v.dtype == jnp.float64 and g.dtype == jnp.float64


def test_is_closed_matches_counting_edges_by_rows():
    """The one-key edge count agrees with np.unique over edge rows, closed and open."""
    rng = np.random.default_rng(3)
    closed = trimesh.creation.icosphere(subdivisions=2)
    F = np.asarray(closed.faces, dtype=np.int64)
    perm = rng.permutation(F.max() + 1)  # vertex ids in no particular order
    for faces in (F, perm[F], perm[F][1:], np.vstack([perm[F], perm[F][:1]])):
        e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        _, counts = np.unique(e, axis=0, return_counts=True)
        assert fieldmod._is_closed(faces) == bool((counts == 2).all())
    assert fieldmod._is_closed(perm[F]) and not fieldmod._is_closed(perm[F][1:])


def test_a_pickled_field_evaluates_after_loading():
    """Pickled inside x64 it is the same field; loaded outside x64 (int32 index arrays, float32 values)
    its jitted lookup still runs (the descent keeps its carry's dtype) and agrees to float32."""
    import pickle

    f = build_distance_field(_box())
    x = jnp.asarray(np.random.default_rng(4).random((64, 3)))
    ref = np.asarray(jax.jit(lambda g, p: g.sdf(p))(f, x))
    same = pickle.loads(pickle.dumps(f))
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda g, p: g.sdf(p))(same, x)), ref)
    with jax.enable_x64(False):
        narrow = pickle.loads(pickle.dumps(f))
    assert narrow.child.dtype == jnp.int32
    out = np.asarray(jax.jit(lambda g, p: g.sdf(p))(narrow, x))
    np.testing.assert_allclose(out, ref, atol=1e-6)
