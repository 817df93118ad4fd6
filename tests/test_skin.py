"""Bone heat: against the original's attachment.out, analytic cases, fallbacks, the walk, the matrix."""

import dataclasses
import types

import igl
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
import trimesh
from conftest import require_shared

from rigjax.errors import SkinningError
from rigjax.field import SignedDistance, build_distance_field
from rigjax.geometry import point_segment_distances
from rigjax.io.pinocchio import read_attachment_out, read_skeleton_out, round_weight
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.params import default_options
from rigjax.skin import (
    bone_heat,
    bone_heat_arrays,
    bone_heat_jax,
    bone_segments,
    cotangent_weights,
    heat_mask,
    heat_system,
    line_of_sight,
)

SKIN = default_options().skin

FAST = ["test", "cheb", "Model1", "Model5"]
SLOW = ["Model2", "Model3", "Model4", "Model6", "Model7", "Model8"]


def _mesh_path(name):
    folder = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
    return require_shared("corpus", folder, f"{name}.obj")


def _check_valid(W, n, B):
    assert W.shape == (n, B) and W.dtype == np.float64
    assert np.all(np.isfinite(W)) and (W >= 0).all() and (W <= 1).all()
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)


def _against_reference(name):
    ref = require_shared("reference", "pinocchio")
    mesh = load_mesh(_mesh_path(name))
    joints, parents = read_skeleton_out(ref / f"{name}_skeleton.out")
    W_ref = read_attachment_out(ref / f"{name}_attachment.out", n_bones=len(joints) - 1)
    # attachment.out is in post-load vertex order: same count, nothing welded or reordered ...
    assert len(W_ref) == mesh.n_vertices and mesh.diagnostics["welded_vertices"] == 0
    jn = mesh.to_normalized(joints)
    # ... and the order lines up: the reference's dominant bone is mostly the nearest bone, which a
    # permutation of the vertices would destroy (independent of our solver).
    heads, tails = bone_segments(jn, parents)
    d = point_segment_distances(mesh.vertices, heads, tails)
    assert (W_ref.argmax(1) == d.argmin(1)).mean() > 0.7
    W, report = bone_heat(mesh, jn, parents)
    _check_valid(W, mesh.n_vertices, len(joints) - 1)
    l1 = np.abs(W - W_ref).sum(axis=1)
    same = (W.argmax(1) == W_ref.argmax(1)).mean()
    print(f"{name}: mean L1 {l1.mean():.4f}, dominant {same:.4f}, {report['seconds']['total']:.2f} s")
    assert l1.mean() <= 0.05
    assert same >= 0.95
    assert report["fallback_components"] == 0 and report["zero_rows"] == 0


@pytest.mark.parametrize("name", FAST)
def test_matches_pinocchio_attachment(name):
    _against_reference(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW)
def test_matches_pinocchio_attachment_slow(name):
    _against_reference(name)


# --- analytic cases -----------------------------------------------------------------------------


def _capsule(center=(0.5, 0.5, 0.5), half=0.3, radius=0.06, n_theta=24, n_cyl=40, n_cap=8):
    """Closed capsule along x (cylinder x in center +- half), rings every ~0.015, none at the centre."""
    a_left = np.linspace(np.pi, np.pi / 2, n_cap + 1)[1:]
    a_right = np.linspace(np.pi / 2, 0, n_cap + 1)[1:-1]
    xs = np.concatenate(
        [
            -half + radius * np.cos(a_left),
            np.linspace(-half, half, n_cyl)[1:],
            half + radius * np.cos(a_right),
        ]
    )
    rho = np.concatenate([radius * np.sin(a_left), np.full(n_cyl - 1, radius), radius * np.sin(a_right)])
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    rings = np.stack(
        [np.repeat(xs, n_theta), np.outer(rho, np.cos(th)).ravel(), np.outer(rho, np.sin(th)).ravel()], 1
    )
    V = np.vstack([[-half - radius, 0, 0], rings, [half + radius, 0, 0]])
    n, m = len(xs), n_theta
    idx = 1 + np.arange(n * m).reshape(n, m)
    nxt = np.roll(idx, -1, axis=1)
    F = [np.stack([np.zeros(m, int), nxt[0], idx[0]], 1)]
    F.append(np.stack([idx[:-1], nxt[:-1], nxt[1:]], -1).reshape(-1, 3))
    F.append(np.stack([idx[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 3))
    F.append(np.stack([np.full(m, len(V) - 1), idx[-1], nxt[-1]], 1))
    F = np.vstack(F).astype(np.int64)
    t = trimesh.Trimesh(V, F, process=False)
    if t.volume < 0:
        F = F[:, ::-1]
    return V + np.asarray(center), F


def _two_bones(center=(0.5, 0.5, 0.5), half=0.3):
    c = np.asarray(center)
    J = np.array([c - [half, 0, 0], c, c + [half, 0, 0]])
    return J, np.array([-1, 0, 1])


def test_two_bone_capsule_is_exact_away_from_the_joint():
    V, F = _capsule()
    J, P = _two_bones()
    W, rep = bone_heat_arrays(V, F, J, P)
    _check_valid(W, len(V), 2)
    x = V[:, 0] - 0.5
    # Bone 0 is joint 1 -> joint 0 (x < 0.5), bone 1 is joint 2 -> joint 1 (x > 0.5).
    middle0, middle1 = np.abs(x + 0.15) < 0.016, np.abs(x - 0.15) < 0.016
    assert middle0.sum() >= 48 and middle1.sum() >= 48
    assert W[middle0, 0].min() > 0.985 and W[middle1, 1].min() > 0.985
    assert W[x < -0.3, 0].min() > 0.9995 and W[x > 0.3, 1].min() > 0.9995
    # Along the cylinder the system is the 1D equation -w'' + 3 H (w - [x < 0]) = 0 with H = 1/r^2
    # (unhalved cot sum ~ 2 * cell area * Laplacian, S = 6 cell areas), whose solution is
    # w0 = 1 - exp(x / lam) / 2 for x < 0, exp(-x / lam) / 2 for x > 0, lam = r / sqrt(3).
    lam = 0.06 / np.sqrt(3)
    cyl = np.abs(x) <= 0.25
    w_1d = np.where(x < 0, 1 - 0.5 * np.exp(x / lam), 0.5 * np.exp(-x / lam))
    assert np.abs(W[cyl, 0] - w_1d[cyl]).max() < 0.015
    # The blend is monotone along the capsule and symmetric under x -> -x.
    order = np.argsort(x)
    assert np.all(np.diff(W[order, 0]) <= 1e-6 + 1e-3 * (np.abs(np.diff(x[order])) < 1e-9))
    mirror = np.array([np.argmin(np.linalg.norm(V - [1 - v[0], v[1], v[2]], axis=1)) for v in V])
    assert np.linalg.norm(V[mirror] - V * [-1, 1, 1] - [1, 0, 0], axis=1).max() < 1e-9
    np.testing.assert_allclose(W[:, 0], W[mirror, 1], atol=1e-6)
    # At the joint the two bones share the vertex about equally.
    mid = np.abs(x) < 0.02
    assert mid.any() and np.all(np.abs(W[mid, 0] - 0.5) < 0.25)
    assert rep["no_visible_bone"] == 0 and rep["fallback_components"] == 0


def test_single_bone_gets_everything():
    V, F = _capsule()
    W, _ = bone_heat_arrays(V, F, np.array([[0.3, 0.5, 0.5], [0.7, 0.5, 0.5]]), [-1, 0])
    np.testing.assert_array_equal(W, np.ones((len(V), 1)))


def test_heat_weight_changes_the_blend():
    V, F = _capsule()
    J, P = _two_bones()
    W1, _ = bone_heat_arrays(V, F, J, P)
    W3, _ = bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, heat_weight=3.0))
    x = V[:, 0] - 0.5
    band = (np.abs(x) > 0.02) & (np.abs(x) < 0.1)
    # More heat, sharper transition: the dominant bone's weight grows near the joint.
    assert (W3[band].max(1) - W1[band].max(1)).min() > -1e-9
    assert (W3[band].max(1) - W1[band].max(1)).mean() > 1e-3


def test_disconnected_pieces_never_nan_and_sum_to_one():
    """A capsule, a separate closed sphere far from the bones and a floating triangle outside."""
    V0, F0 = _capsule()
    s = trimesh.creation.icosphere(2, radius=0.05)
    V1 = np.asarray(s.vertices) + [0.5, 0.8, 0.5]  # beside the capsule, not touching it
    tri = np.array([[0.2, 0.2, 0.2], [0.25, 0.2, 0.2], [0.2, 0.25, 0.2]])
    lonely = np.array([[0.9, 0.9, 0.9]])  # referenced by no face
    V = np.vstack([V0, V1, tri, lonely])
    F = np.vstack([F0, np.asarray(s.faces) + len(V0), np.array([[0, 1, 2]]) + len(V0) + len(V1)])
    J, P = _two_bones()
    W, rep = bone_heat_arrays(V, F, J, P)
    _check_valid(W, len(V), 2)
    # The sphere and the triangle see no bone (the walk leaves the volume), nor the lonely vertex.
    assert rep["fallback_components"] == 3 and rep["fallback_vertices"] == len(V1) + 4
    # The capsule is unchanged by the extra pieces.
    W0, _ = bone_heat_arrays(V0, F0, J, P)
    np.testing.assert_allclose(W[: len(V0)], W0, atol=1e-9)
    # The pieces take their nearest bones: the sphere straddles x = 0.5, the triangle is at x ~ 0.2,
    # the lonely vertex nearest bone 1.
    n1 = slice(len(V0), len(V0) + len(V1))
    assert W[n1][V1[:, 0] < 0.48, 0].min() > 0.5 and W[n1][V1[:, 0] > 0.52, 1].min() > 0.5
    np.testing.assert_allclose(W[len(V0) + len(V1) :], [[1, 0], [1, 0], [1, 0], [0, 1]])


def test_zero_rows_fall_back_to_nearest_bone():
    V, F = _capsule()
    J, P = _two_bones()
    drop_all = dataclasses.replace(SKIN, min_weight=2.0)  # drops every weight
    W, rep = bone_heat_arrays(V, F, J, P, params=drop_all)
    _check_valid(W, len(V), 2)
    assert rep["zero_rows"] == len(V)
    d = point_segment_distances(V, *bone_segments(J, P))
    np.testing.assert_array_equal(W.argmax(1), d.argmin(1))


def test_bad_inputs_raise_skinning_error():
    V, F = _capsule()
    J, P = _two_bones()
    with pytest.raises(SkinningError, match="parent"):
        bone_heat_arrays(V, F, J, [-1, 0, 2])
    with pytest.raises(SkinningError):
        bone_heat_arrays(V, F, J[:2], P)
    with pytest.raises(SkinningError):
        bone_heat_arrays(V, F + len(V), J, P)
    with pytest.raises(SkinningError):
        bone_heat_arrays(V * np.nan, F, J, P)
    with pytest.raises(SkinningError, match="sign_type"):
        bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, sign_type="parity"))


# --- pieces -------------------------------------------------------------------------------------


class _Torus:
    """Exact signed distance of a torus around the z axis (major R, minor r), negative inside."""

    def __init__(self, R=0.3, r=0.1):
        self.R, self.r, self.calls = R, r, 0

    def value(self, P):
        self.calls += 1
        P = np.asarray(P)
        q = np.hypot(np.hypot(P[:, 0], P[:, 1]) - self.R, P[:, 2])
        return q - self.r


def test_line_of_sight_analytic_torus():
    T = _Torus()
    # Inside the tube along a short chord: visible. Across the hole (outside by up to 0.2): not.
    starts = np.array([[0.3, 0.0, 0.09], [0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [0.39, 0.0, 0.0]])
    ends = np.array([[0.3, 0.0, -0.09], [-0.3, 0.0, 0.0], [0.3, 0.5, 0.0], [0.5, 0.0, 0.0]])
    for skip in (False, True):
        vis, _ = line_of_sight(T, starts, ends, 0.002, 100, lipschitz_skip=skip)
        assert vis.tolist() == [True, False, False, False]
    # A chord between two tube-centre points at angles +-phi leaves the tube by 0.3 (1 - cos phi) - 0.1
    # at its middle: visible when that is below the tolerance, not above it.
    for out, expect in ((0.001, True), (0.003, False)):
        phi = np.arccos(1 - (0.1 + out) / 0.3)
        a, b = 0.3 * np.array([[np.cos(phi), np.sin(phi), 0.0], [np.cos(phi), -np.sin(phi), 0.0]])
        for skip in (False, True):
            vis, _ = line_of_sight(T, a[None], b[None], 0.002, 100, lipschitz_skip=skip)
            assert vis.tolist() == [expect], (out, skip)


def test_lipschitz_skip_equals_the_full_walk():
    """For an exact distance, skipping provably-safe samples never changes the answer."""
    T = _Torus()
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, (4000, 2))
    rad = rng.uniform(0.0, 0.12, (4000, 2))
    pts = np.stack(
        [
            (0.3 + rad * np.cos(ang)) * np.cos(ang[:, ::-1]),
            (0.3 + rad * np.cos(ang)) * np.sin(ang[:, ::-1]),
            rad * np.sin(ang),
        ],
        -1,
    )
    a, b = pts[:, 0], pts[:, 1]
    full, calls_full = line_of_sight(T, a, b)
    fast, _ = line_of_sight(T, a, b, lipschitz_skip=True)
    assert 0.05 < full.mean() < 0.95
    np.testing.assert_array_equal(full, fast)
    # Starts on the surface (value 0, like mesh vertices), given as start_values.
    c = np.stack(
        [
            (0.3 + 0.1 * np.cos(ang[:, 0])) * np.cos(ang[:, 1]),
            (0.3 + 0.1 * np.cos(ang[:, 0])) * np.sin(ang[:, 1]),
            0.1 * np.sin(ang[:, 0]),
        ],
        -1,
    )
    full_c, _ = line_of_sight(T, c, b)
    fast_c, _ = line_of_sight(T, c, b, lipschitz_skip=True, start_values=np.zeros(len(c)))
    assert 0.05 < full_c.mean() < 0.95
    np.testing.assert_array_equal(full_c, fast_c)
    # Brute force: the original walk, one segment at a time, every sample in order.
    for i in range(0, 4000, 97):
        inc = np.linalg.norm(b[i] - a[i]) / 100
        at_end = T.value(b[i][None])[0]
        ok, left, k = True, np.linalg.norm(b[i] - a[i]), 1
        while left >= 0:
            s = T.value((a[i] + k * (b[i] - a[i]) / 100)[None])[0]
            if s > 0.002:
                ok = False
                break
            if s + at_end + left <= 0.002:
                break
            left -= inc
            k += 1
        assert full[i] == ok
    assert calls_full <= 10  # blocks of 1, 2, 4, ... samples


def test_signed_distance_sign_types_agree():
    V, F = _capsule()
    rng = np.random.default_rng(2)
    P = rng.uniform(0.1, 0.9, (500, 3)) * [1, 0.3, 0.3] + [0, 0.35, 0.35]
    # Exact distance to the capsule's axis segment minus the radius (polygonal error ~ 1e-3).
    d = point_segment_distances(P, np.array([[0.2, 0.5, 0.5]]), np.array([[0.8, 0.5, 0.5]]))
    exact = d[:, 0] - 0.06
    vals = {t: SignedDistance(V, F, t).value(P) for t in SignedDistance.SIGN_TYPES}
    for t, v in vals.items():
        assert np.abs(v - exact).max() < 2e-3, t
    np.testing.assert_allclose(vals["fast_winding_number"], vals["winding_number"], atol=1e-12)


def test_user_field_gives_the_same_weights():
    """A field object with only ``.value`` (as rigjax.field.DistanceField offers) is used as given."""
    V, F = _capsule()
    J, P = _two_bones()

    class Wrapped:
        def __init__(self):
            self.inner, self.n = SignedDistance(V, F), 0

        def value(self, X):
            self.n += len(X)
            return self.inner.value(X)

    f = Wrapped()
    W_user, rep = bone_heat_arrays(V, F, J, P, field=f)
    W_def, _ = bone_heat_arrays(V, F, J, P)
    assert f.n > 0 and "field_evaluations" not in rep
    np.testing.assert_allclose(W_user, W_def, atol=1e-12)


def test_project_distance_field_gives_nearly_the_same_weights():
    V, F = _capsule()
    mesh = mesh_from_arrays(V, F)
    J = mesh.to_normalized(_two_bones()[0])
    df = build_distance_field(mesh, 0.003, 8)
    W, _ = bone_heat(mesh, J, [-1, 0, 1], field=df)
    W0, _ = bone_heat(mesh, J, [-1, 0, 1])
    _check_valid(W, mesh.n_vertices, 2)
    assert np.abs(W - W0).sum(1).mean() < 0.02


def test_cotangent_weights_are_twice_libigl_without_regularisation():
    V, F = _capsule()
    L = igl.cotmatrix(V, F)  # negative semidefinite: diagonal < 0
    off = L - sp.diags(L.diagonal())  # +(cot a + cot b) / 2
    W0 = cotangent_weights(V, F, eps=0.0)
    assert abs(W0 - 2 * off).max() < 1e-9 * abs(W0).max()
    np.testing.assert_allclose(np.asarray(W0.sum(1)).ravel(), -2 * L.diagonal(), rtol=1e-9, atol=1e-9)
    # The 1e-6 regularisation is the original's: it shrinks each cot by |axb| / (1e-6 + |axb|).
    W6 = cotangent_weights(V, F, eps=1e-6)
    assert (W6 - W0).nnz > 0 and abs(W6).max() < abs(W0).max()


def test_heat_system_structure():
    V, F = _capsule()
    rng = np.random.default_rng(3)
    HS = rng.uniform(0, 1, len(V))
    A = heat_system(V, F, HS)
    assert abs(A - A.T).max() < 1e-12
    # Rows: A_ii - HS_i = sum_j W_ij, i.e. A @ 1 = HS (the Laplacian annihilates constants).
    np.testing.assert_allclose(A @ np.ones(len(V)), HS, atol=1e-9)


def test_skin_params_reach_every_entry_point():
    """A changed SkinParams changes the mask and the weights of bone_heat, heat_mask and
    bone_heat_jax alike (and the default object is what ``params=None`` means)."""
    V, F = _capsule()
    mesh = mesh_from_arrays(V, F)
    J = mesh.to_normalized(_two_bones()[0])
    P = [-1, 0, 1]
    W0, rep0 = bone_heat(mesh, J, P)
    Wd, _ = bone_heat(mesh, J, P, params=SKIN)
    np.testing.assert_array_equal(W0, Wd)
    # A cone no offset can enter (dot > 1) rejects every walk: no vertex sees a bone, and the whole
    # capsule falls back to its nearest bones.
    blind = dataclasses.replace(SKIN, cone_dot=1.5)  # beyond any cosine (the schema would refuse it)
    _, rep = heat_mask(mesh.vertices, mesh.faces, J, P, params=blind)
    assert rep0["walks"] > 0 and rep0["fallback_components"] == 0
    assert rep["walks"] == 0 and rep["no_visible_bone"] == mesh.n_vertices and rep["fallback_components"] == 1
    hot0, _ = heat_mask(mesh.vertices, mesh.faces, J, P)
    hotter = dataclasses.replace(SKIN, heat_weight=5.0)
    W5, _ = bone_heat(mesh, J, P, params=hotter)
    assert np.abs(W5 - W0).max() > 1e-3
    W5_jax = bone_heat_jax(mesh.vertices, mesh.faces, J, P, hot0, params=hotter)
    np.testing.assert_allclose(np.asarray(W5_jax), W5, atol=1e-10)


def test_skipping_changes_nothing_on_a_real_mesh():
    mesh = load_mesh(_mesh_path("test"))
    joints, parents = read_skeleton_out(require_shared("reference", "pinocchio", "test_skeleton.out"))
    jn = mesh.to_normalized(joints)
    W_skip, rep_skip = bone_heat(mesh, jn, parents)
    W_full, rep_full = bone_heat(mesh, jn, parents, params=dataclasses.replace(SKIN, lipschitz_skip=False))
    assert rep_skip["field_evaluations"] < 0.5 * rep_full["field_evaluations"]
    np.testing.assert_array_equal(W_skip, W_full)


def _against_reference_octree(name, max_l1):
    """With the project's octree distance field (as the original uses its own), nearly exact."""
    ref = require_shared("reference", "pinocchio")
    mesh = load_mesh(_mesh_path(name))
    joints, parents = read_skeleton_out(ref / f"{name}_skeleton.out")
    W_ref = read_attachment_out(ref / f"{name}_attachment.out")
    W, rep = bone_heat(mesh, mesh.to_normalized(joints), parents, field=build_distance_field(mesh))
    _check_valid(W, mesh.n_vertices, len(joints) - 1)
    l1 = np.abs(W - W_ref).sum(axis=1)
    print(f"{name} (octree): mean L1 {l1.mean():.5f}, max {l1.max():.4f}")
    assert l1.mean() <= max_l1
    assert (W.argmax(1) == W_ref.argmax(1)).mean() >= 0.999
    # Up to the file's 1e-4 rounding the weights are the original's.
    assert (np.abs(round_weight(W) - W_ref) < 1e-9).mean() >= 0.999


def test_matches_pinocchio_attachment_with_octree_field():
    _against_reference_octree("test", 0.002)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cheb", "Model1"])
def test_matches_pinocchio_attachment_with_octree_field_slow(name):
    _against_reference_octree(name, 0.002)


def test_bone_heat_jax_matches_and_its_gradient_is_right():
    V, F = _capsule()
    J = np.array([[0.2, 0.5, 0.5], [0.5, 0.51, 0.49], [0.8, 0.5, 0.52]])
    P = [-1, 0, 1]
    hot, _ = heat_mask(V, F, J, P)
    W_np, _ = bone_heat_arrays(V, F, J, P)
    W_jx = jax.jit(lambda j: bone_heat_jax(V, F, j, P, hot))(jnp.asarray(J))
    np.testing.assert_allclose(np.asarray(W_jx), W_np, atol=1e-10)

    c = np.random.default_rng(4).normal(size=W_np.shape)

    @jax.jit
    def loss(j):
        return jnp.sum(c * bone_heat_jax(V, F, j, P, hot))

    g = np.asarray(jax.jit(jax.grad(loss))(jnp.asarray(J)))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 1e-3
    h = 1e-6
    for j, k in [(1, 0), (1, 1), (2, 2), (0, 1)]:
        e = np.zeros_like(J)
        e[j, k] = h
        fd = (float(loss(jnp.asarray(J + e))) - float(loss(jnp.asarray(J - e)))) / (2 * h)
        assert abs(fd - g[j, k]) <= 1e-4 * max(1.0, abs(fd)), (j, k, fd, g[j, k])


def test_progress_on_stderr_changes_nothing(capsys):
    """From ``progress_vertices`` on, bone heat reports its phases on stderr; the weights do not
    depend on it, nor (beyond round-off) on how many bones share a triangular solve."""
    V, F = _capsule()
    J = np.array([[0.3, 0.5, 0.5], [0.45, 0.5, 0.5], [0.55, 0.5, 0.5], [0.7, 0.5, 0.5]])
    P = [-1, 0, 1, 2]
    W0, _ = bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, progress_vertices=0))
    assert capsys.readouterr().err == ""
    W0b, _ = bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, progress_vertices=len(V) + 1))
    assert capsys.readouterr().err == ""
    W1, _ = bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, progress_vertices=len(V)))
    err = capsys.readouterr().err
    assert "[rigjax] attach: factored" in err and "solved bones 3/3" in err and "lines of sight" in err
    np.testing.assert_array_equal(W0, W0b)
    np.testing.assert_array_equal(W1, W0)
    for k in (1, 2, 100):
        Wk, _ = bone_heat_arrays(V, F, J, P, params=dataclasses.replace(SKIN, solve_bones=k))
        np.testing.assert_allclose(Wk, W0, rtol=0, atol=1e-13)


def test_walks_in_chunks_give_the_same_mask():
    """Lines of sight walked a few at a time (bounded memory) see exactly what one batch sees."""
    V, F = _capsule()
    J = np.array([[0.3, 0.5, 0.5], [0.45, 0.52, 0.5], [0.55, 0.5, 0.48], [0.7, 0.5, 0.5]])
    P = [-1, 0, 1, 2]
    field = build_distance_field(types.SimpleNamespace(vertices=V, faces=F))  # V is normalized
    for f in (None, field):
        hot, rep = heat_mask(V, F, J, P, field=f)
        hot7, rep7 = heat_mask(V, F, J, P, field=f, params=dataclasses.replace(SKIN, walk_chunk=7))
        assert rep["walks"] > 7 and rep7["field_calls"] > rep["field_calls"]
        np.testing.assert_array_equal(hot7, hot)


def test_decimated_solve_is_close_and_only_for_manifold_meshes():
    """Above ``decimate_vertices`` the heat is solved on a decimated copy and carried back: valid
    weights near the full solve's (the cost in accuracy the benchmark reports); a mesh the edge
    collapse cannot take (a non-manifold edge) is solved in full."""
    V, F = _capsule()
    V, F = trimesh.remesh.subdivide(V, F)
    J = np.array([[0.3, 0.5, 0.5], [0.45, 0.5, 0.5], [0.55, 0.5, 0.5], [0.7, 0.5, 0.5]])
    P = [-1, 0, 1, 2]
    W, rep = bone_heat_arrays(V, F, J, P)
    assert "decimated" not in rep  # the default threshold is far above this mesh
    coarse = dataclasses.replace(SKIN, decimate_vertices=1000, decimate_faces=len(F) // 4)
    Wd, rep_d = bone_heat_arrays(V, F, J, P, params=coarse)
    _check_valid(Wd, len(V), 3)
    assert rep_d["vertices"] == len(V) and rep_d["decimated"]["faces"] <= len(F) // 4
    assert {"decimate", "transfer", "total"} <= set(rep_d["seconds"])
    assert np.abs(Wd - W).sum(axis=1).mean() < 0.05
    assert (Wd.argmax(1) == W.argmax(1)).mean() > 0.95
    a, b = F[0, 0], F[0, 1]  # an edge of two faces; a fin on it makes three
    Vf = np.vstack([V, (V[a] + V[b]) / 2 + [0.0, 0.0, 0.01]])
    _, rep_f = bone_heat_arrays(Vf, np.vstack([F, [[a, b, len(V)]]]), J, P, params=coarse)
    assert "decimated" not in rep_f and rep_f["vertices"] == len(Vf)
