"""Forward kinematics, LBS and DQS on synthetic rigs (brute-force and analytic checks)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from rigjax import deform
from rigjax.geometry import rotation_about_axis

# A 4-joint chain up the y axis with a side branch: 0 root, 1 above 0, 2 above 1, 3 to the side of 1.
REST = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 0.0]])
PARENTS = (-1, 0, 1, 1)


def _random_rotations(rng, shape):
    return Rotation.random(int(np.prod(shape)), random_state=rng).as_matrix().reshape(shape + (3, 3))


def test_rotation_conversions_agree_with_scipy():
    rng = np.random.default_rng(0)
    r = Rotation.random(200, random_state=rng)
    # include the identity and 180-degree turns, where naive conversions break
    extra = Rotation.from_rotvec([[0, 0, 0], [np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [1e-9, 0, 0]])
    r = Rotation.concatenate([r, extra])
    m = r.as_matrix()
    np.testing.assert_allclose(deform.axis_angle_to_matrix(r.as_rotvec()), m, atol=1e-12)
    np.testing.assert_allclose(deform.quaternion_to_matrix(r.as_quat()), m, atol=1e-12)
    q = np.asarray(deform.matrix_to_quaternion(m))
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(q * r.as_quat(), axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(deform.axis_angle_to_matrix(deform.matrix_to_axis_angle(m)), m, atol=1e-10)
    a, b = Rotation.random(2, random_state=rng)
    np.testing.assert_allclose(
        deform.quaternion_to_matrix(deform.quaternion_multiply(a.as_quat(), b.as_quat())),
        (a * b).as_matrix(),
        atol=1e-12,
    )


def test_gradient_of_axis_angle_is_finite_at_zero():
    g = jax.grad(lambda a: jnp.sum(deform.axis_angle_to_matrix(a) ** 3))(jnp.zeros(3))
    assert np.all(np.isfinite(g))


def test_fk_formats_agree_and_keep_bone_lengths():
    rng = np.random.default_rng(1)
    r = Rotation.random(5 * 4, random_state=rng)
    mats = r.as_matrix().reshape(5, 4, 3, 3)
    trans = rng.normal(size=(5, 3))
    w1, p1 = deform.forward_kinematics(mats, REST, PARENTS, trans)
    w2, p2 = deform.forward_kinematics(r.as_quat().reshape(5, 4, 4), REST, PARENTS, trans)
    w3, p3 = deform.forward_kinematics(r.as_rotvec().reshape(5, 4, 3), REST, PARENTS, trans)
    np.testing.assert_allclose(p1, p2, atol=1e-12)
    np.testing.assert_allclose(p1, p3, atol=1e-12)
    np.testing.assert_allclose(w1, w3, atol=1e-12)
    for j in range(1, 4):
        L = np.linalg.norm(np.asarray(p1)[:, j] - np.asarray(p1)[:, PARENTS[j]], axis=1)
        np.testing.assert_allclose(L, np.linalg.norm(REST[j] - REST[PARENTS[j]]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(p1)[:, 0], REST[0] + trans, atol=1e-12)
    # brute force: joint 2's position is R0 (R1 (rest2 - rest1)) + R0 (rest1 - rest0) + root
    r0, r01 = mats[:, 0], mats[:, 0] @ mats[:, 1]
    expect = trans + REST[0] + r0 @ (REST[1] - REST[0]) + r01 @ (REST[2] - REST[1])
    np.testing.assert_allclose(np.asarray(p1)[:, 2], expect, atol=1e-12)


def test_bad_parents_are_rejected():
    with pytest.raises(ValueError):
        deform.forward_kinematics(np.zeros((4, 3)), REST, (0, -1, 1, 1))


def _box_rig():
    """Vertices of a box split into three rigid parts, one per bone (one-hot weights)."""
    box = trimesh.creation.box(extents=(0.3, 2.0, 0.3))
    box = box.subdivide().subdivide()
    v = np.asarray(box.vertices) + [0, 1.0, 0]  # y in [0, 2]
    side = trimesh.creation.box(extents=(1.0, 0.2, 0.2)).vertices + [0.5, 1.0, 0.0]
    v = np.concatenate([v, side])
    w = np.zeros((len(v), 3))
    n_box = len(box.vertices)
    w[:n_box][v[:n_box, 1] < 1.0, 0] = 1.0  # bone 0: joint 1 -> 0, moves with joint 0's frame
    w[:n_box][v[:n_box, 1] >= 1.0, 1] = 1.0  # bone 1: joint 2 -> 1, moves with joint 1's frame
    w[n_box:, 2] = 1.0  # bone 2: joint 3 -> 1, also joint 1's frame
    return v, w


def test_identity_pose_reproduces_rest_mesh():
    v, w = _box_rig()
    rng = np.random.default_rng(2)
    w_smooth = rng.random(w.shape)
    w_smooth /= w_smooth.sum(1, keepdims=True)
    tr, pos = deform.pose_bones(np.zeros((4, 3)), REST, PARENTS)
    np.testing.assert_allclose(pos, REST, atol=1e-15)
    for ww in (w, w_smooth):
        np.testing.assert_allclose(deform.lbs(v, ww, tr), v, atol=1e-12)
        np.testing.assert_allclose(deform.dqs(v, ww, tr), v, atol=1e-12)


def test_single_joint_rotation_moves_its_rigid_parts_brute_force():
    v, w = _box_rig()
    rot = np.zeros((4, 3))
    rot[1] = [0.0, 0.0, np.pi / 2]  # joint 1 turns by 90 degrees about z
    tr, pos = deform.pose_bones(rot, REST, PARENTS)
    out = np.asarray(deform.lbs(v, w, tr))
    r = Rotation.from_rotvec(rot[1]).as_matrix()
    moved = w[:, 0] == 0
    expect = v.copy()
    expect[moved] = (v[moved] - REST[1]) @ r.T + REST[1]
    np.testing.assert_allclose(out, expect, atol=1e-12)
    # the upper segment now points along -x: joint 2 at (-1, 1, 0)
    np.testing.assert_allclose(np.asarray(pos)[2], [-1.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(pos)[3], [0.0, 2.0, 0.0], atol=1e-12)


def test_lbs_and_dqs_agree_for_rigid_weights():
    v, w = _box_rig()
    rng = np.random.default_rng(3)
    rots = _random_rotations(rng, (6, 4))
    tr, _ = deform.pose_bones(rots, REST, PARENTS, rng.normal(size=(6, 3)))
    np.testing.assert_allclose(deform.lbs(v, w, tr), deform.dqs(v, w, tr), atol=1e-10)


def _tube(n_rings=41, n_around=24, radius=0.25, length=2.0):
    """A closed tube along y (rings of vertices from y = 0 to ``length``, two cap centres)."""
    y = np.linspace(0.0, length, n_rings)
    a = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([radius * np.cos(a), np.zeros_like(a), radius * np.sin(a)], 1)
    v = np.concatenate([ring + [0, yy, 0] for yy in y] + [[[0, 0, 0]], [[0, length, 0]]])
    faces = []
    for i in range(n_rings - 1):
        for k in range(n_around):
            a0, a1 = i * n_around + k, i * n_around + (k + 1) % n_around
            b0, b1 = a0 + n_around, a1 + n_around
            faces += [[a0, b0, a1], [a1, b0, b1]]
    c0, c1 = len(v) - 2, len(v) - 1
    last = (n_rings - 1) * n_around
    for k in range(n_around):
        faces.append([c0, (k + 1) % n_around, k])
        faces.append([c1, last + k, last + (k + 1) % n_around])
    return v, np.array(faces)


def _twist_capsule():
    """A tube along y from 0 to 2 with two bones (joints at y = 0, 1, 2), weights blending at y = 1."""
    v, _ = _tube()
    rest = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])
    s = np.clip((v[:, 1] - 0.5) / 1.0, 0.0, 1.0)
    w = np.stack([1 - s, s], 1)  # bone 0 moves with joint 0, bone 1 with joint 1
    return v, w, rest


def test_dqs_does_not_collapse_under_a_180_degree_twist():
    v, w, rest = _twist_capsule()
    rot = np.zeros((3, 3))
    rot[1] = [0.0, np.pi, 0.0]  # twist joint 1 half a turn about the bone axis
    tr, _ = deform.pose_bones(rot, rest, (-1, 0, 1))
    mid = np.abs(v[:, 1] - 1.0) < 0.05
    r_rest = np.linalg.norm(v[mid][:, [0, 2]], axis=1)
    r_lbs = np.linalg.norm(np.asarray(deform.lbs(v, w, tr))[mid][:, [0, 2]], axis=1)
    r_dqs = np.linalg.norm(np.asarray(deform.dqs(v, w, tr))[mid][:, [0, 2]], axis=1)
    assert r_rest.min() > 0.2
    assert r_lbs.max() < 0.1 * r_rest.min()  # candy-wrapper: LBS collapses to the axis
    np.testing.assert_allclose(r_dqs, r_rest, rtol=1e-6)  # DQS of a pure twist keeps the radius


def test_batching_over_frames_equals_looping_and_jit():
    v, w, rest = _twist_capsule()
    rng = np.random.default_rng(4)
    rots = Rotation.random(7 * 3, random_state=rng).as_rotvec().reshape(7, 3, 3) * 0.5
    trans = rng.normal(size=(7, 3))
    par = (-1, 0, 1)

    @jax.jit
    def pose(rots, trans, v, w):
        tr, pos = deform.pose_bones(rots, rest, par, trans)
        return deform.lbs(v, w, tr), deform.dqs(v, w, tr), pos

    lb, dq, pos = pose(rots, trans, v, w)
    assert lb.shape == (7, len(v), 3) and pos.shape == (7, 3, 3)
    for t in range(7):
        tr, p = deform.pose_bones(rots[t], rest, par, trans[t])
        np.testing.assert_allclose(lb[t], deform.lbs(v, w, tr), atol=1e-12)
        np.testing.assert_allclose(dq[t], deform.dqs(v, w, tr), atol=1e-12)
        np.testing.assert_allclose(pos[t], p, atol=1e-12)


def test_skinning_is_differentiable_in_the_pose():
    v, w, rest = _twist_capsule()

    def loss(a):
        tr, _ = deform.pose_bones(a, rest, (-1, 0, 1))
        return jnp.sum(deform.dqs(v, w, tr) ** 2) + jnp.sum(deform.lbs(v, w, tr) ** 2)

    a0 = jnp.array([[0.1, 0.2, 0.3], [0.3, -0.2, 0.1], [0.0, 0.0, 0.0]])
    g = jax.grad(loss)(a0)
    eps = 1e-6
    e = np.zeros((3, 3))
    e[1, 0] = eps
    fd = (loss(a0 + e) - loss(a0 - e)) / (2 * eps)
    np.testing.assert_allclose(g[1, 0], fd, rtol=1e-5)


def test_float64_whatever_the_global_flag():
    """rigjax computes in float64 inside its functions even when the user runs JAX in float32, and
    agrees with the numpy Rodrigues of rigjax.geometry."""
    rng = np.random.default_rng(7)
    aa = rng.normal(size=(5, 3))
    v = rng.normal(size=(6, 3))
    w = rng.dirichlet(np.ones(3), size=6)
    with jax.enable_x64(False):
        m = deform.axis_angle_to_matrix(aa)
        tr, pos = deform.pose_bones(rng.normal(size=(4, 3)), REST, PARENTS)
        out = deform.lbs(v, w, tr)
    assert m.dtype == jnp.float64 and tr.dtype == jnp.float64 and out.dtype == jnp.float64
    for a, r in zip(aa, np.asarray(m)):
        n = np.linalg.norm(a)
        np.testing.assert_allclose(r, rotation_about_axis(a / n, n), atol=1e-14)
