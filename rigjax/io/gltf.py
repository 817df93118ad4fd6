"""Skinned (optionally animated) glTF 2.0 ``.glb`` writer, with pygltflib.

Layout: node 0 is the mesh (untransformed) with skin 0; nodes 1..J are the joints, in the rig's
order, each translated from its parent by its rest offset (the root by its rest position) with no
rest rotation, so joint j's inverse bind matrix is a translation by ``-rest_j`` (stored
column-major). The skin's ``skeleton`` is the root joint's node. Bone weights (V, J-1) (bone b =
joint b+1 to its parent) become joint weights: bone b moves with joint ``parents[b+1]``'s frame
(:mod:`rigjax.deform`), so its weight goes to that joint. Each vertex keeps its four largest joint
weights, renormalised (``[gltf] max_influences``). The optional animation has one LINEAR rotation
sampler per joint and a LINEAR translation sampler on the root, times in seconds.

With texture coordinates and materials (a :class:`rigjax.mesh.Appearance`), the mesh has one
primitive per material, all sharing the vertex attributes (``TEXCOORD_0`` included); the
materials, textures, samplers and images are written as given, the images inside the GLB.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pygltflib as gl

from ..errors import RigError
from ..params import GltfParams, default_options

__all__ = ["GltfError", "joint_weights", "limit_influences", "read_materials", "side_names", "vertex_normals",
           "with_rig_materials", "write_rig_glb"]


class GltfError(RigError):
    """The arrays given to the glTF writer are inconsistent."""


def joint_weights(weights: np.ndarray, parents) -> np.ndarray:
    """Bone weights (V, J-1) -> joint weights (V, J): bone b's weight goes to joint ``parents[b+1]``.

    A (V, J) array is returned unchanged.
    """
    w = np.asarray(weights, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    J = len(par)
    if w.ndim != 2 or w.shape[1] not in (J - 1, J):
        raise GltfError(f"weights must be (V, {J - 1}) bone or (V, {J}) joint weights, got {w.shape}")
    if w.shape[1] == J:
        return w
    out = np.zeros((len(w), J))
    np.add.at(out.T, par[1:], w.T)
    return out


def side_names(names, positions, tol: float = 1e-9) -> list[str]:
    """Joint names with the anatomical side as Blender's suffixes, from the template's positions.

    Templates have y up and the character facing +z, so its left is at +x: a joint at x > 0 gets
    ``.L``, at x < 0 ``.R``, and the side letter that tells a mirrored pair apart (``l`` / ``r``,
    e.g. Pinocchio's ``lhand`` at -x and ``rhand`` at +x) is dropped: ``lhand`` -> ``hand.R``,
    ``rhand`` -> ``hand.L``. Joints on the mirror plane keep their names. If the result is not
    unique, the suffixes go on the names as they are.

    Parameters
    ----------
    names : J joint names. positions : (J, 3) template positions (y up, facing +z).
    """
    names = [str(n) for n in names]
    P = np.asarray(positions, dtype=np.float64).reshape(len(names), 3)
    span = max(float(np.ptp(P, axis=0).max()) if len(P) else 0.0, 1e-12)
    out = list(names)
    for j, n in enumerate(names):
        x = P[j, 0]
        if abs(x) <= tol * span:
            continue
        base = n
        mirror = P[j] * [-1.0, 1.0, 1.0]
        for k, m in enumerate(names):
            if k == j or len(m) != len(n) or np.abs(P[k] - mirror).max() > 1e-6 * span:
                continue
            diff = [i for i in range(len(n)) if n[i] != m[i]]
            if len(diff) == 1 and {n[diff[0]], m[diff[0]]} == {"l", "r"}:
                base = n[: diff[0]] + n[diff[0] + 1 :]
        out[j] = base + (".L" if x > 0 else ".R")
    if len(set(out)) != len(out):
        eps = tol * span
        side = np.where(P[:, 0] > eps, ".L", np.where(P[:, 0] < -eps, ".R", ""))
        out = [n + str(sfx) for n, sfx in zip(names, side, strict=True)]
    return out


def limit_influences(w: np.ndarray, k: int = 4, fallback: np.ndarray | None = None):
    """Keep each row's ``k`` largest (positive) weights, renormalised.

    Parameters
    ----------
    w : (V, J) non-negative joint weights.
    k : influences kept per vertex.
    fallback : (V,) joint for rows with no positive weight (default joint 0).

    Returns
    -------
    indices : (V, k) int joint indices (unused slots 0 with weight 0).
    weights : (V, k) float32, each row summing to 1 within float32 rounding.
    """
    w = np.clip(np.asarray(w, dtype=np.float64), 0.0, None)
    V = len(w)
    if w.shape[1] < k:
        w = np.pad(w, ((0, 0), (0, k - w.shape[1])))  # padded columns have weight 0 and end as joint 0
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top = np.take_along_axis(w, order, 1)
    total = top.sum(1)
    empty = total <= 0
    if np.any(empty):
        fb = np.zeros(V, dtype=np.int64) if fallback is None else np.asarray(fallback, dtype=np.int64)
        order[empty] = 0
        order[empty, 0] = fb[empty]
        top[empty] = 0.0
        top[empty, 0] = 1.0
        total = top.sum(1)
    top = (top / total[:, None]).astype(np.float32)
    order = np.where(top > 0, order, 0)
    # make the float32 sum exactly 1 by putting the rounding residual on the largest weight
    for _ in range(2):
        top[:, 0] += np.float32(1.0) - top.sum(1, dtype=np.float32)
    return order.astype(np.int64), top


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(V, 3) float32 area-weighted unit vertex normals of (V, 3) vertices and (F, 3) faces."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, f[:, c], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.where(length > 1e-20, length, 1.0), [0.0, 1.0, 0.0])
    return n.astype(np.float32)


class _Blob:
    def __init__(self, gltf: gl.GLTF2):
        self.gltf = gltf
        self.data = bytearray()

    def add(self, arr: np.ndarray, ctype: int, atype: str, target: int | None = None, minmax: bool = False):
        arr = np.ascontiguousarray(arr)
        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        self.data += arr.tobytes()
        self.gltf.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=offset, byteLength=arr.nbytes, target=target)
        )
        count = arr.shape[0]
        acc = gl.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1, componentType=ctype, count=count, type=atype
        )
        if minmax:
            flat = arr.reshape(count, -1)
            cast = int if ctype != gl.FLOAT else float
            acc.min = [cast(x) for x in flat.min(0)]
            acc.max = [cast(x) for x in flat.max(0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def add_bytes(self, data: bytes) -> int:
        """A buffer view of raw bytes (an image); returns its index."""
        while len(self.data) % 4:
            self.data.append(0)
        self.gltf.bufferViews.append(gl.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(data)))
        self.data += data
        return len(self.gltf.bufferViews) - 1


def write_rig_glb(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    parents,
    names,
    weights: np.ndarray,
    animation=None,
    *,
    normals: bool | np.ndarray = True,
    uv: np.ndarray | None = None,
    face_material: np.ndarray | None = None,
    materials=None,
    max_influences: int | None = None,
    params: GltfParams | None = None,
) -> Path:
    """Write a skinned glTF 2.0 binary.

    Parameters
    ----------
    path : output ``.glb``.
    vertices : (V, 3) rest vertices. faces : (F, 3) triangle indices.
    joints : (J, 3) rest joint positions (same coordinates). parents : (J,) ints, -1 root, parents first.
    names : J joint names.
    weights : (V, J-1) bone weights (or (V, J) joint weights).
    animation : None, a :class:`rigjax.motion.Motion`, or ``(times (T,) s, rotations (T, J, 4) local
        quaternions xyzw, root_translation (T, 3))``; ``root_translation`` is the root's
        displacement from its rest position.
    normals : True (area-weighted vertex normals), False (none) or (V, 3) normals to write.
    uv : optional (V, 2) texture coordinates, glTF convention (origin at the image's top left).
    face_material : optional (F,) material index per face (-1: none); one primitive per material.
    materials : optional :class:`rigjax.mesh.Appearance` (or anything with ``materials``,
        ``textures``, ``samplers`` (glTF JSON dicts) and ``images`` (``(bytes, mime)``)) that
        ``face_material`` indexes. Without ``uv`` the materials' textures are left out.
    max_influences : joints per vertex, at most 4; overrides ``params.max_influences``.
    params : GltfParams, default ``default_options().gltf``.

    Returns the path. Raises :class:`GltfError` on inconsistent shapes.
    """
    path = Path(path)
    params = default_options().gltf if params is None else params
    k = int(params.max_influences if max_influences is None else max_influences)
    if not 1 <= k <= 4:
        raise GltfError(f"max_influences must be 1..4 (one JOINTS_0 set), got {k}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    rest = np.asarray(joints, dtype=np.float64)
    par = [int(p) for p in np.asarray(parents).reshape(-1)]
    names = [str(n) for n in names]
    J = len(par)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise GltfError(f"{path}: vertices must be (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise GltfError(f"{path}: face indices out of range 0..{len(v) - 1}")
    if rest.shape != (J, 3) or len(names) != J:
        raise GltfError(
            f"{path}: need (J, 3) joints, J parents and J names, got {rest.shape}, {J}, {len(names)}"
        )
    if par[0] != -1 or any(not 0 <= p < j for j, p in enumerate(par) if j):
        raise GltfError(f"{path}: parents must start with the root (-1) and list parents first")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(rest))):
        raise GltfError(f"{path}: non-finite vertices or joints")
    wj = joint_weights(weights, par)
    if len(wj) != len(v):
        raise GltfError(f"{path}: {len(wj)} weight rows for {len(v)} vertices")
    nearest = np.argmin(((v[:, None, :] - rest[None]) ** 2).sum(-1), axis=1) if len(v) else np.zeros(0, int)
    mat = None if face_material is None else np.asarray(face_material, dtype=np.int64).reshape(-1)
    n_mat = len(materials.materials) if materials is not None else 0
    if mat is not None and (len(mat) != len(f) or (len(mat) and (mat.min() < -1 or mat.max() >= n_mat))):
        raise GltfError(f"{path}: face_material must be (F,) indices -1..{n_mat - 1}")
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape != (len(v), 2) or not np.all(np.isfinite(uv)):
            raise GltfError(f"{path}: uv must be ({len(v)}, 2) finite, got {uv.shape}")
    nrm = None
    if not isinstance(normals, bool):
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != v.shape or not np.all(np.isfinite(nrm)):
            raise GltfError(f"{path}: normals must be {v.shape} finite, got {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        nrm = np.where(length > 1e-12, nrm / np.where(length > 1e-12, length, 1.0), vertex_normals(v, f))
    idx, wts = limit_influences(np.nan_to_num(wj), k, fallback=nearest)
    if k < 4:
        idx = np.pad(idx, ((0, 0), (0, 4 - k)))
        wts = np.pad(wts, ((0, 0), (0, 4 - k)))

    g = gl.GLTF2(asset=gl.Asset(version="2.0", generator="rigjax"))
    blob = _Blob(g)
    attrs = gl.Attributes()
    attrs.POSITION = blob.add(v.astype(np.float32), gl.FLOAT, gl.VEC3, gl.ARRAY_BUFFER, minmax=True)
    if normals is not False:
        n_out = vertex_normals(v, f) if nrm is None else nrm.astype(np.float32)
        attrs.NORMAL = blob.add(n_out, gl.FLOAT, gl.VEC3, gl.ARRAY_BUFFER)
    if uv is not None:
        attrs.TEXCOORD_0 = blob.add(uv.astype(np.float32), gl.FLOAT, gl.VEC2, gl.ARRAY_BUFFER)
    jtype, jdtype = (gl.UNSIGNED_BYTE, np.uint8) if J <= 256 else (gl.UNSIGNED_SHORT, np.uint16)
    attrs.JOINTS_0 = blob.add(idx.astype(jdtype), jtype, gl.VEC4, gl.ARRAY_BUFFER)
    attrs.WEIGHTS_0 = blob.add(wts.astype(np.float32), gl.FLOAT, gl.VEC4, gl.ARRAY_BUFFER)
    itype, idtype = (gl.UNSIGNED_SHORT, np.uint16) if len(v) < 65535 else (gl.UNSIGNED_INT, np.uint32)
    prims = []
    groups = [-1] if mat is None else [int(x) for x in np.unique(mat)]
    for m in groups:
        part = f if mat is None else f[mat == m]
        indices = blob.add(part.reshape(-1).astype(idtype), itype, gl.SCALAR, gl.ELEMENT_ARRAY_BUFFER)
        prim = gl.Primitive(attributes=attrs, indices=indices)
        if m >= 0:
            prim.material = m
        prims.append(prim)
    g.meshes.append(gl.Mesh(name="body", primitives=prims))
    if materials is not None and mat is not None and (mat >= 0).any():
        _add_materials(g, blob, materials, textured=uv is not None)

    ibm = np.broadcast_to(np.eye(4), (J, 4, 4)).copy()
    ibm[:, :3, 3] = -rest
    ibm_acc = blob.add(np.transpose(ibm, (0, 2, 1)).astype(np.float32), gl.FLOAT, gl.MAT4)  # column-major

    g.nodes.append(gl.Node(name="body", mesh=0, skin=0))
    for j in range(J):
        t = rest[j] if par[j] < 0 else rest[j] - rest[par[j]]
        kids = [c + 1 for c in range(J) if par[c] == j]
        node = gl.Node(name=names[j], translation=[float(x) for x in t])
        if kids:
            node.children = kids
        g.nodes.append(node)
    g.skins.append(gl.Skin(name="rig", inverseBindMatrices=ibm_acc, skeleton=1, joints=list(range(1, J + 1))))
    g.scenes.append(gl.Scene(nodes=[0, 1]))
    g.scene = 0

    if animation is not None:
        times, quats, root_tr = _animation_arrays(animation, J, path)
        t_acc = blob.add(times.astype(np.float32), gl.FLOAT, gl.SCALAR, minmax=True)
        samplers, channels = [], []
        for j in range(J):
            out = blob.add(quats[:, j].astype(np.float32), gl.FLOAT, gl.VEC4)
            samplers.append(gl.AnimationSampler(input=t_acc, output=out, interpolation=gl.ANIM_LINEAR))
            channels.append(
                gl.AnimationChannel(sampler=j, target=gl.AnimationChannelTarget(node=j + 1, path=gl.ROTATION))
            )
        out = blob.add((rest[0] + root_tr).astype(np.float32), gl.FLOAT, gl.VEC3)
        samplers.append(gl.AnimationSampler(input=t_acc, output=out, interpolation=gl.ANIM_LINEAR))
        channels.append(
            gl.AnimationChannel(sampler=J, target=gl.AnimationChannelTarget(node=1, path=gl.TRANSLATION))
        )
        g.animations.append(gl.Animation(name="motion", samplers=samplers, channels=channels))

    while len(blob.data) % 4:
        blob.data.append(0)
    g.buffers.append(gl.Buffer(byteLength=len(blob.data)))
    g.set_binary_blob(bytes(blob.data))
    path.parent.mkdir(parents=True, exist_ok=True)
    g.save_binary(str(path))
    return path


def read_materials(path: str | Path) -> SimpleNamespace:
    """The materials, textures, samplers (glTF JSON dicts) and images (``(bytes, mime)``) of a
    ``.glb`` written by :func:`write_rig_glb`, as attributes of a namespace."""
    path = Path(path)
    try:
        g = gl.GLTF2().load_binary(str(path))
        blob = g.binary_blob() or b""
    except Exception as e:  # pygltflib raises many types for a broken file
        raise GltfError(f"{path}: cannot read ({type(e).__name__}: {e})") from None
    images = []
    for im in g.images:
        view = g.bufferViews[im.bufferView] if im.bufferView is not None else None
        if view is None:
            raise GltfError(f"{path}: image without a buffer view (not written by rigjax)")
        start = view.byteOffset or 0
        images.append((bytes(blob[start : start + view.byteLength]), im.mimeType or "image/png"))
    return SimpleNamespace(
        materials=tuple(_pruned(m.to_dict()) for m in g.materials),
        textures=tuple(_pruned(t.to_dict()) for t in g.textures),
        samplers=tuple(_pruned(s.to_dict()) for s in g.samplers),
        images=tuple(images),
    )


def with_rig_materials(appearance, path: str | Path):
    """``appearance`` (a :class:`rigjax.mesh.Appearance` read from a rig folder's ``mesh.obj``,
    whose ``usemtl material_K`` names index the rig's materials) with the materials of the rig's
    ``.glb`` at ``path``."""
    looks = read_materials(path)
    names = [m.get("name", "") for m in appearance.materials]
    index = np.array(
        [int(k.group(1)) if (k := re.fullmatch(r"material_(\d+)", n)) else -1 for n in names] + [-1]
    )
    index[index >= len(looks.materials)] = -1
    return dataclasses.replace(
        appearance, material=index[appearance.material], materials=looks.materials, textures=looks.textures,
        samplers=looks.samplers, images=looks.images,
    )


def _pruned(obj):
    """A glTF JSON object without null values and empty ``extensions`` / ``extras``."""
    if isinstance(obj, dict):
        return {
            k: _pruned(v) for k, v in obj.items()
            if v is not None and not (k in ("extensions", "extras") and not v)
        }
    if isinstance(obj, list):
        return [_pruned(v) for v in obj]
    return obj


def _add_materials(g: gl.GLTF2, blob: _Blob, looks, textured: bool) -> None:
    """Append the materials (and, when ``textured``, their textures, samplers and images)."""
    used: set[str] = set()

    def strip(obj):  # textureInfos out, for a mesh without TEXCOORD_0
        if isinstance(obj, dict):
            for key in [k for k in obj if k.endswith("Texture")]:
                del obj[key]
            for val in obj.values():
                strip(val)

    def extensions(obj):
        if isinstance(obj, dict):
            used.update((obj.get("extensions") or {}).keys())
            for val in obj.values():
                extensions(val)
        elif isinstance(obj, list):
            for val in obj:
                extensions(val)

    for m in looks.materials:
        m = copy.deepcopy(dict(m))
        if not textured:
            strip(m)
        extensions(m)
        g.materials.append(gl.Material.from_dict(m))
    if not textured:
        g.extensionsUsed = sorted(used)
        return
    for s in looks.samplers:
        g.samplers.append(gl.Sampler.from_dict(copy.deepcopy(dict(s))))
    for t in looks.textures:
        extensions(t)
        g.textures.append(gl.Texture.from_dict(copy.deepcopy(dict(t))))
    for data, mime in looks.images:
        g.images.append(gl.Image(bufferView=blob.add_bytes(data), mimeType=mime))
    g.extensionsUsed = sorted(used)


def _animation_arrays(animation, J: int, path: Path):
    if hasattr(animation, "quaternions") and hasattr(animation, "root_translation"):
        times, quats, root_tr = animation.times, animation.quaternions(), animation.root_translation
    else:
        try:
            times, quats, root_tr = animation
        except (TypeError, ValueError):
            raise GltfError(
                f"{path}: animation must be a Motion or (times, rotations, root_translation)"
            ) from None
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    quats = np.asarray(quats, dtype=np.float64)
    root_tr = np.asarray(root_tr, dtype=np.float64)
    T = len(times)
    if quats.shape != (T, J, 4) or root_tr.shape != (T, 3):
        raise GltfError(f"{path}: animation needs ({T}, {J}, 4) rotations and ({T}, 3) root translations")
    if T == 0 or not np.all(np.diff(times.astype(np.float32)) > 0) or times[0] < 0:
        raise GltfError(f"{path}: animation times must be non-negative and strictly increasing (in float32)")
    n = np.linalg.norm(quats, axis=-1, keepdims=True)
    if not np.all(np.isfinite(quats)) or np.any(n < 1e-12) or not np.all(np.isfinite(root_tr)):
        raise GltfError(f"{path}: animation rotations or translations are not finite / zero quaternions")
    quats = quats / n
    for t in range(1, T):  # sign continuity for the interpolation
        flip = np.sum(quats[t] * quats[t - 1], axis=-1) < 0
        quats[t, flip] *= -1
    return times, quats, root_tr
