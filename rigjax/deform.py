"""Forward kinematics, linear blend skinning and dual-quaternion skinning in JAX.

Conventions
-----------
* A rig has J joints with rest positions ``rest_joints`` (J, 3) (the mesh's coordinates) and
  ``parents`` (J,) with ``-1`` for the root; parents precede their children.
* Every joint carries a frame that at rest is axis-aligned with the world and sits at the joint.
  A pose gives each joint a *local rotation* relative to its parent's frame and the root a
  translation (its displacement from the rest position). Joint j's rotation turns everything
  below j about j.
* Bone b (``0 <= b < J - 1``) is the segment from joint ``b + 1`` to its parent ``p = parents[b + 1]``
  (Pinocchio's convention, as in ``attachment.out``). It moves rigidly with the frame of ``p``, so
  its skinning transform is ``M_p = G_p @ T(-rest_p)``: ``G_p`` is ``p``'s posed frame and ``T`` a
  translation. Bones that share a parent joint share a transform.
* Quaternions are ``(x, y, z, w)`` (glTF and scipy order).

All functions are pure functions of arrays, broadcast over leading frame axes ``...`` and are
jit-able; ``parents`` must be concrete (a tuple, list or numpy array), not a traced value. They
run in float64 (:func:`rigjax._x64.float64`); differentiate or jit them inside
``jax.enable_x64(True)`` to keep float64 throughout.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from ._x64 import float64

__all__ = [
    "axis_angle_to_matrix",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "matrix_to_axis_angle",
    "quaternion_multiply",
    "as_rotation_matrix",
    "forward_kinematics",
    "skinning_transforms",
    "bone_transforms",
    "pose_bones",
    "lbs",
    "dqs",
]


# --------------------------------------------------------------------------- rotations


@float64
def axis_angle_to_matrix(aa):
    """Rodrigues' formula. ``aa`` (..., 3) axis times angle (radians) -> (..., 3, 3).

    Smooth at zero (Taylor branch), so gradients are finite for the identity.
    """
    aa = jnp.asarray(aa)
    t2 = jnp.sum(aa * aa, axis=-1)
    small = t2 < 1e-12
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2s)
    k = _skew(aa)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=k.dtype), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


@float64
def quaternion_to_matrix(q):
    """Unit quaternion ``q`` (..., 4) as (x, y, z, w) -> rotation matrix (..., 3, 3).

    ``q`` is normalised first, so any non-zero quaternion is accepted.
    """
    q = jnp.asarray(q)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            jnp.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


@float64
def matrix_to_quaternion(r):
    """Rotation matrix (..., 3, 3) -> unit quaternion (..., 4) as (x, y, z, w) with ``w >= 0``.

    Shepperd's method: of the four algebraically equal candidates the best-conditioned is used.
    """
    r = jnp.asarray(r)
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # 4 * (w^2, x^2, y^2, z^2)
    d = jnp.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    s = jnp.sqrt(jnp.maximum(d, 1e-30))  # 2|w|, 2|x|, 2|y|, 2|z|
    # each candidate row is (x, y, z, w) * (2 * that component)
    c_w = jnp.stack([m21 - m12, m02 - m20, m10 - m01, d[..., 0]], -1) / s[..., 0:1]
    c_x = jnp.stack([d[..., 1], m01 + m10, m02 + m20, m21 - m12], -1) / s[..., 1:2]
    c_y = jnp.stack([m01 + m10, d[..., 2], m12 + m21, m02 - m20], -1) / s[..., 2:3]
    c_z = jnp.stack([m02 + m20, m12 + m21, d[..., 3], m10 - m01], -1) / s[..., 3:4]
    cands = jnp.stack([c_w, c_x, c_y, c_z], -2)  # (..., 4, 4)
    best = jnp.argmax(d, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., 3:4] < 0, -q, q)


@float64
def matrix_to_axis_angle(r):
    """Rotation matrix (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]."""
    q = matrix_to_quaternion(r)
    v = q[..., :3]
    n = jnp.linalg.norm(v, axis=-1)
    small = n < 1e-12
    ns = jnp.where(small, 1.0, n)
    angle = 2.0 * jnp.arctan2(n, q[..., 3])
    scale = jnp.where(small, 2.0, angle / ns)
    return v * scale[..., None]


@float64
def quaternion_multiply(a, b):
    """Hamilton product ``a * b`` of quaternions (..., 4) in (x, y, z, w) order."""
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + jnp.cross(av, bv)
    w = aw * bw - jnp.sum(av * bv, axis=-1, keepdims=True)
    return jnp.concatenate([v, w], -1)


@float64
def as_rotation_matrix(rotations, n_joints: int | None = None, kind: str = "auto"):
    """Rotations in any of the accepted forms -> matrices (..., J, 3, 3).

    ``kind``: ``"axis_angle"`` (..., J, 3), ``"quaternion"`` (..., J, 4) xyzw, ``"matrix"``
    (..., J, 3, 3) or ``"auto"``: matrices when the trailing shape is (J, 3, 3) (with ``n_joints``
    given) or (3, 3), quaternions for a trailing 4, axis-angle for a trailing 3.
    """
    r = jnp.asarray(rotations)
    if kind == "auto":
        if (
            r.ndim >= 2
            and r.shape[-2:] == (3, 3)
            and (n_joints is None or (r.ndim >= 3 and r.shape[-3] == n_joints))
        ):
            kind = "matrix"
        elif r.shape[-1] == 4:
            kind = "quaternion"
        elif r.shape[-1] == 3:
            kind = "axis_angle"
        else:
            raise ValueError(f"cannot tell the rotation format of an array of shape {r.shape}")
    if kind == "matrix":
        return r
    if kind == "quaternion":
        return quaternion_to_matrix(r)
    if kind == "axis_angle":
        return axis_angle_to_matrix(r)
    raise ValueError(f"unknown rotation kind {kind!r}")


# --------------------------------------------------------------------------- kinematics


def _parents_tuple(parents: Sequence[int] | np.ndarray) -> tuple[int, ...]:
    p = tuple(int(x) for x in np.asarray(parents).reshape(-1))
    if not p or p[0] != -1 or any(not (0 <= q < j) for j, q in enumerate(p) if j > 0):
        raise ValueError("parents must start with the root (-1) and list each parent before its children")
    return p


def _homogeneous(rot, trans):
    """(..., 3, 3) and (..., 3) -> (..., 4, 4)."""
    top = jnp.concatenate([rot, trans[..., :, None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], -2)


@float64
def forward_kinematics(rotations, rest_joints, parents, root_translation=None, *, kind: str = "auto"):
    """Posed joint frames from local joint rotations.

    Parameters
    ----------
    rotations : (..., J, 3) axis-angle, (..., J, 4) quaternions (xyzw) or (..., J, 3, 3) matrices;
        joint j's rotation relative to its parent's frame (see :func:`as_rotation_matrix`).
    rest_joints : (J, 3) rest positions.
    parents : (J,) concrete ints, ``-1`` for the root, parents first.
    root_translation : (..., 3) displacement of the root from its rest position, or None.

    Returns
    -------
    world : (..., J, 4, 4) posed frames ``G_j`` (world rotation, posed joint position).
    positions : (..., J, 3) posed joint positions.
    """
    par = _parents_tuple(parents)
    rest = jnp.asarray(rest_joints)
    rot = as_rotation_matrix(rotations, len(par), kind)
    batch = rot.shape[:-3]
    if root_translation is None:
        root_translation = jnp.zeros(batch + (3,), dtype=rot.dtype)
    root_translation = jnp.asarray(root_translation)
    batch = jnp.broadcast_shapes(batch, root_translation.shape[:-1])
    rot = jnp.broadcast_to(rot, batch + rot.shape[-3:])
    world_r = [rot[..., 0, :, :]]
    world_t = [jnp.broadcast_to(root_translation, batch + (3,)) + jnp.broadcast_to(rest[0], batch + (3,))]
    for j in range(1, len(par)):
        p = par[j]
        world_r.append(world_r[p] @ rot[..., j, :, :])
        world_t.append(world_t[p] + jnp.einsum("...ij,j->...i", world_r[p], rest[j] - rest[p]))
    wr = jnp.stack(world_r, -3)
    wt = jnp.stack(world_t, -2)
    return _homogeneous(wr, wt), wt


@float64
def skinning_transforms(world, rest_joints):
    """Per-joint skinning matrices ``M_j = G_j @ T(-rest_j)`` (..., J, 4, 4): rest point -> posed."""
    world = jnp.asarray(world)
    rest = jnp.asarray(rest_joints)
    r = world[..., :3, :3]
    t = world[..., :3, 3] - jnp.einsum("...jik,jk->...ji", r, rest)
    return _homogeneous(r, t)


@float64
def bone_transforms(joint_transforms, parents):
    """Bone skinning matrices (..., J-1, 4, 4): bone b uses joint ``parents[b + 1]``'s matrix."""
    par = _parents_tuple(parents)
    return jnp.asarray(joint_transforms)[..., np.asarray(par[1:], dtype=np.int64), :, :]


@float64
def pose_bones(rotations, rest_joints, parents, root_translation=None, *, kind: str = "auto"):
    """Shortcut: local rotations -> (bone transforms (..., J-1, 4, 4), joint positions (..., J, 3))."""
    world, pos = forward_kinematics(rotations, rest_joints, parents, root_translation, kind=kind)
    return bone_transforms(skinning_transforms(world, rest_joints), parents), pos


# --------------------------------------------------------------------------- skinning


@float64
def lbs(vertices, weights, transforms):
    """Linear blend skinning.

    Parameters
    ----------
    vertices : (V, 3) rest vertices.
    weights : (V, B) skin weights (rows normally sum to 1).
    transforms : (..., B, 4, 4) rest -> posed matrices of the bones.

    Returns
    -------
    (..., V, 3) posed vertices ``sum_b w_vb (A_b v + t_b)``.
    """
    v = jnp.asarray(vertices)
    w = jnp.asarray(weights)
    t = jnp.asarray(transforms)[..., :3, :]
    blended = jnp.einsum("vb,...bij->...vij", w, t)  # (..., V, 3, 4)
    return jnp.einsum("...vij,vj->...vi", blended[..., :3], v) + blended[..., 3]


def _dual_quaternions(transforms):
    """Rigid (..., B, 4, 4) -> real and dual parts (..., B, 4) (xyzw)."""
    t = jnp.asarray(transforms)
    qr = matrix_to_quaternion(t[..., :3, :3])
    tq = jnp.concatenate([t[..., :3, 3], jnp.zeros_like(t[..., :1, 3])], -1)
    qd = 0.5 * quaternion_multiply(tq, qr)
    return qr, qd


@float64
def dqs(vertices, weights, transforms):
    """Dual-quaternion skinning (Kavan et al. 2008) with rigid bone transforms.

    Same arguments and result as :func:`lbs`; ``transforms`` must be rigid (rotation + translation).
    Each vertex's bone quaternions are sign-aligned with those of its highest-weighted bone, blended,
    and normalised by the real part's norm.
    """
    v = jnp.asarray(vertices)
    w = jnp.asarray(weights)
    qr, qd = _dual_quaternions(transforms)  # (..., B, 4)
    pivot = jnp.argmax(w, axis=1)  # (V,)
    dots = jnp.einsum("...bk,...vk->...vb", qr, qr[..., pivot, :])
    sw = jnp.broadcast_to(w, dots.shape) * jnp.where(dots < 0, -1.0, 1.0)  # (..., V, B)
    br = jnp.einsum("...vb,...bk->...vk", sw, qr)
    bd = jnp.einsum("...vb,...bk->...vk", sw, qd)
    n = jnp.linalg.norm(br, axis=-1, keepdims=True)
    br = br / n
    bd = bd / n
    r, w0 = br[..., :3], br[..., 3:]
    d, we = bd[..., :3], bd[..., 3:]
    v = jnp.broadcast_to(v, r.shape)
    rotated = v + 2.0 * jnp.cross(r, jnp.cross(r, v) + w0 * v)
    trans = 2.0 * (w0 * d - we * r + jnp.cross(r, d))
    return rotated + trans
