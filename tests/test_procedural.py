"""Procedural characters: one watertight manifold, ground-truth joints inside, symmetric, Pinocchio's axes."""

import dataclasses
import math

import igl
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from rigjax import load_skeleton
from rigjax.params import FrozenMap, default_options
from rigjax.procedural import (
    make_biped,
    make_box,
    make_capsule,
    make_open_sphere,
    make_quadruped,
    make_sphere,
    make_two_spheres,
)

MIRROR = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def biped():
    return make_biped()


@pytest.fixture(scope="module")
def quadruped():
    return make_quadruped()


@pytest.fixture(scope="module", params=["biped", "quadruped", "biped_t", "biped_seed", "quadruped_seed"])
def character(request):
    return {
        "biped": lambda: make_biped(),
        "quadruped": lambda: make_quadruped(),
        "biped_t": lambda: make_biped(pose="t"),
        "biped_seed": lambda: make_biped(seed=7),
        "quadruped_seed": lambda: make_quadruped(seed=11),
    }[request.param]()


def edge_counts(F):
    """(undirected edges (E, 2), use count (E,), directed edges (3F, 2))."""
    d = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e, counts = np.unique(np.sort(d, 1), axis=0, return_counts=True)
    return e, counts, d


def n_components(V, F):
    e, _, _ = edge_counts(F)
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(V), len(V)))
    return connected_components(A, directed=False)[0]


def signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def assert_closed_manifold(V, F, components=1):
    e, counts, d = edge_counts(F)
    assert (counts == 2).all(), "every edge must have exactly two faces (watertight, edge-manifold)"
    assert len(np.unique(d, axis=0)) == len(d), "each directed edge once: consistent winding"
    assert n_components(V, F) == components
    assert len(np.unique(F)) == len(V), "no unreferenced vertices"
    # Euler characteristic of `components` spheres.
    assert len(V) - len(e) + len(F) == 2 * components
    assert signed_volume(V, F) > 0, "faces point outward"


# ------------------------------------------------------------------------------------------ characters
def test_character_is_one_closed_manifold(character):
    assert_closed_manifold(character.vertices, character.faces)
    assert character.vertices.dtype == np.float64 and character.faces.dtype == np.int64


def test_joints_in_template_order(character):
    skel = load_skeleton(character.skeleton)
    assert character.names == skel.names
    assert character.joints.shape == (skel.n_joints, 3)
    assert np.isfinite(character.joints).all()


def test_joints_deep_inside(character):
    """Each joint is the centre of a sphere of the union: at least ~its radius deep."""
    V, F, J = character.vertices, character.faces, character.joints
    w = igl.fast_winding_number(V, F, J)
    assert (w > 0.99).all(), dict(zip(character.names, w.round(3), strict=True))
    S, _, _, _ = igl.signed_distance(J, V, F)
    # The smallest radius of any part ending at the joint.
    radius = np.full(len(J), np.inf)
    for p in character.parts:
        for end, r in ((p.a, p.ra), (p.b, p.rb)):
            hit = np.linalg.norm(J - np.asarray(end), axis=1) < 1e-12
            radius[hit] = np.minimum(radius[hit], r * min(1.0, p.squash_z))
    assert np.isfinite(radius).all(), "every joint is a part's axis endpoint"
    segments = character.params["segments"]
    assert (S < -0.95 * radius * math.cos(math.pi / segments)).all()


def test_left_is_negative_x_and_axes(character):
    J = {n: p for n, p in zip(character.names, character.joints, strict=True)}
    for n, p in J.items():
        if n[0] == "l":
            assert p[0] < 0, n
        elif n[0] == "r":
            assert p[0] > 0, n
        else:
            assert p[0] == 0.0, n
    if character.skeleton == "human":
        assert J["head"][1] > J["shoulders"][1] > J["back"][1] > J["hips"][1] > J["lknee"][1] > J["lankle"][1]
        assert J["lfoot"][2] > J["lankle"][2], "toes point forward (+z)"
    else:
        assert J["head"][2] > J["shoulders"][2] > J["back"][2] > J["hips"][2] > J["tail"][2], "faces +z"
        assert J["lthigh"][1] > J["lhknee"][1] > J["lhfoot"][1]
        assert J["lshoulder"][1] > J["lfknee"][1] > J["lffoot"][1]
        assert J["neck"][1] > J["shoulders"][1]


def test_symmetric_about_x0(character):
    V, J = character.vertices, character.joints
    d, _ = cKDTree(V).query(V * MIRROR)
    assert d.max() < 1e-9 * np.ptp(V, 0).max(), "the vertex set is its own mirror image"
    skel = load_skeleton(character.skeleton)
    for j, i in enumerate(skel.symmetric):
        if i >= 0:
            np.testing.assert_allclose(J[j] * MIRROR, J[i], atol=1e-12)


def test_limbs_are_separate(biped, quadruped):
    """Points between limbs are outside: the legs do not touch, nor the arms the torso."""
    b = {n: p for n, p in zip(biped.names, biped.joints, strict=True)}
    q = {n: p for n, p in zip(quadruped.names, quadruped.joints, strict=True)}
    between = [
        (biped, 0.5 * (b["lknee"] + b["rknee"])),
        (biped, 0.5 * (b["lankle"] + b["rankle"])),
        (biped, np.array([0.5 * (b["lhand"][0] + b["lthigh"][0] - 0.12), b["lhand"][1], 0.0])),
        (quadruped, 0.5 * (q["lhknee"] + q["rhknee"])),
        (quadruped, 0.5 * (q["lfknee"] + q["rfknee"])),
        (quadruped, 0.5 * (q["lhknee"] + q["lfknee"])),
    ]
    for c, p in between:
        assert igl.fast_winding_number(c.vertices, c.faces, p[None])[0] < 0.01, (c.skeleton, p)


def test_deterministic_and_seeded_variation():
    a, b = make_biped(seed=3), make_biped(seed=3)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.joints, b.joints)
    c = make_biped(seed=4)
    assert np.abs(c.joints - a.joints).max() > 1e-3
    default = default_options().procedural.biped
    variation = default_options().procedural.variation
    ratios = np.array([a.params[k] / default[k] for k in default if k.endswith(("_length", "_radius"))])
    assert (np.abs(ratios - 1) <= variation + 1e-12).all() and np.abs(ratios - 1).max() > 0.01
    # The joints follow the varied proportions.
    J = {n: p for n, p in zip(a.names, a.joints, strict=True)}
    assert J["lknee"][1] - J["lankle"][1] == pytest.approx(a.params["shin_length"])
    assert np.linalg.norm(J["lelbow"] - J["lshoulder"]) == pytest.approx(a.params["upper_arm_length"])
    # No seed: exactly the defaults.
    d = make_biped()
    assert all(d.params[k] == pytest.approx(v) for k, v in default.items())


def test_pose_and_proportions(biped):
    t = make_biped(pose="t")
    J = {n: p for n, p in zip(t.names, t.joints, strict=True)}
    assert J["lhand"][1] == pytest.approx(J["lshoulder"][1])
    Ja = {n: p for n, p in zip(biped.names, biped.joints, strict=True)}
    drop = Ja["lshoulder"][1] - Ja["lhand"][1]
    arm = biped.params["upper_arm_length"] + biped.params["forearm_length"]
    assert drop == pytest.approx(arm * math.sin(math.radians(45)))
    long_legs = make_biped({"shin_length": 0.6})
    assert long_legs.joint("hips")[1] == pytest.approx(biped.joint("hips")[1] + 0.6 - 0.42)
    with pytest.raises(ValueError, match="unknown"):
        make_biped({"tentacle_length": 1.0})
    with pytest.raises(ValueError):
        make_biped(pose=120.0)


def test_resolution_gives_a_few_thousand_vertices(biped):
    assert 1000 <= len(biped.vertices) <= 10000
    coarse = make_biped(segments=12)
    assert len(coarse.vertices) < len(biped.vertices) / 2
    assert_closed_manifold(coarse.vertices, coarse.faces)


def test_procedural_params_change_the_character(biped, quadruped):
    """The proportions, the variation and the resolution all come from ProceduralParams."""
    base = default_options().procedural
    legs = dict(base.biped, shin_length=0.6)
    tall = make_biped(params=dataclasses.replace(base, biped=FrozenMap(legs)))
    assert tall.joint("hips")[1] == pytest.approx(biped.joint("hips")[1] + 0.6 - base.biped["shin_length"])
    coarse = make_quadruped(params=dataclasses.replace(base, segments=12))
    assert coarse.params["segments"] == 12 and len(coarse.vertices) < len(quadruped.vertices) / 2
    # With a seed, the variation of the params object scales the spread (none at 0).
    still = make_biped(seed=3, params=dataclasses.replace(base, variation=0.0))
    np.testing.assert_allclose(still.joints, biped.joints)
    assert np.abs(make_biped(seed=3).joints - biped.joints).max() > 1e-3
    # The mesh's normalization follows its own params object.
    small = biped.to_mesh(dataclasses.replace(default_options().normalize, longest_side=0.5))
    assert np.ptp(small.vertices, axis=0).max() == pytest.approx(0.5)


def test_to_mesh_needs_no_repair(biped):
    m = biped.to_mesh()
    d = m.diagnostics
    assert m.n_vertices == len(biped.vertices)
    for k in (
        "welded_vertices",
        "collapsed_faces_removed",
        "zero_area_faces_removed",
        "duplicate_faces_removed",
    ):
        assert d[k] == 0, k
    assert d["watertight"] and d["components"] == 1 and d["faces_reoriented"] == 0
    Jn = biped.normalized_joints(m)
    assert (Jn > 0.05).all() and (Jn < 0.95).all()
    np.testing.assert_allclose(m.to_input(Jn), biped.joints, atol=1e-12)


# -------------------------------------------------------------------------------------------- fixtures
def test_sphere_box_capsule():
    V, F = make_sphere(2.0, 3)
    assert_closed_manifold(V, F)
    assert len(V) == 642
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 2.0)
    assert signed_volume(V, F) == pytest.approx(4 / 3 * math.pi * 8, rel=0.02)
    V, F = make_box((1.0, 2.0, 3.0), center=(1.0, 0.0, 0.0))
    assert_closed_manifold(V, F)
    assert len(V) == 8 and len(F) == 12 and signed_volume(V, F) == pytest.approx(6.0)
    np.testing.assert_allclose(V.mean(0), [1.0, 0.0, 0.0])
    V, F = make_capsule(1.0, 0.25, segments=32)
    assert_closed_manifold(V, F)
    assert signed_volume(V, F) == pytest.approx(math.pi * 0.25**2 * 1.0 + 4 / 3 * math.pi * 0.25**3, rel=0.02)
    assert np.ptp(V[:, 1]) == pytest.approx(1.5)


def test_open_sphere_and_two_spheres():
    V, F = make_open_sphere(1.0, 3, cap_height=0.7)
    e, counts, _ = edge_counts(F)
    assert (counts <= 2).all() and (counts == 1).sum() >= 5
    assert len(np.unique(F)) == len(V) and n_components(V, F) == 1
    border = e[counts == 1]
    assert np.all(V[np.unique(border), 1] > 0.5), "the hole is at the top"
    # One boundary loop: the boundary edges form a single cycle.
    A = sp.coo_matrix((np.ones(len(border)), (border[:, 0], border[:, 1])), shape=(len(V), len(V)))
    labels = connected_components(A, directed=False)[1]
    assert len(np.unique(labels[np.unique(border)])) == 1
    V, F = make_two_spheres(1.0, 3.0)
    assert_closed_manifold(V, F, components=2)
    np.testing.assert_array_equal(make_two_spheres()[0], make_two_spheres()[0])
