"""Mesh intake: read, weld, drop degenerate and duplicate faces, orient, normalize, diagnose.

Normalized coordinates follow Pinocchio (``normalizeBoundingBox``): the mesh is centred in the
unit cube with its longest bounding-box side 0.9, ``normalized = input * scale + offset`` with
``scale = 0.9 / max extent`` and ``offset = 0.5 - bbox_centre * scale``.

Readers: OBJ with a small reader of its own (trimesh's OBJ loader can drop or reorder vertices
when normals are present, and per-vertex results must be given back in the file's vertex order);
OFF, PLY, STL, GLB and glTF through trimesh. A glTF scene is merged into one mesh with its node
transforms applied; a *skinned* glTF mesh is placed by its skin instead (the glTF rule: the mesh
node's own transform is ignored, the vertices go to ``joint_world @ inverse_bind``), so it lands in
the frame of its joints. The input file is only ever read.

Open meshes, several components and overlapping parts are accepted and described in
``Mesh.diagnostics`` (a JSON-serialisable dict); only unusable input raises :class:`MeshError`.
"""

from __future__ import annotations

import base64
import io
import json
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import igl
import numpy as np
import scipy.sparse as sp
from PIL import Image
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ._output import SUPPORTED_SUFFIXES  # defined there without numeric imports, for the CLI
from .errors import MeshError
from .params import NormalizeParams, default_options

# Bounding-box diagonals outside this range cannot be prepared in float64 (squared areas over/underflow).
_MIN_SIZE, _MAX_SIZE = 1e-50, 1e50


def _trimesh():
    """The trimesh module, imported on first use: only non-OBJ files need it, and importing it costs
    a ``rigjax rig`` of an OBJ 0.3-0.7 s (trimesh.voxel and friends)."""
    import trimesh  # here, not at the top: see the docstring

    return trimesh


@dataclass(frozen=True, eq=False)
class Appearance:
    """How the input looks: texture coordinates, normals and materials on the input's own corners.

    A vertex of the input is split where its corners have different texture coordinates or
    normals (a UV seam), so the look survives the weld that rigging needs.

    Attributes
    ----------
    vertex : (Va,) int64, the input vertex of each appearance vertex, numbered in order of first
        use by ``faces``.
    faces : (F_in, 3) int64, the input's triangles, in its order, over appearance vertices
        (``vertex[faces]`` are the input faces).
    material : (F_in,) int64, each triangle's index into ``materials``, -1 for none.
    uv : (Va, 2) float64 texture coordinates in glTF's convention (origin at the image's top
        left), or None.
    normal : (Va, 3) float64 unit normals in input coordinates, or None.
    materials, textures, samplers : tuples of glTF JSON objects (dicts); a material's texture
        ``index`` points into ``textures``, a texture's ``source`` into ``images`` and its
        ``sampler`` into ``samplers``.
    images : tuple of ``(data, mime_type)``, encoded PNG or JPEG bytes.
    """

    vertex: np.ndarray
    faces: np.ndarray
    material: np.ndarray
    uv: np.ndarray | None = None
    normal: np.ndarray | None = None
    materials: tuple[dict[str, Any], ...] = ()
    textures: tuple[dict[str, Any], ...] = ()
    samplers: tuple[dict[str, Any], ...] = ()
    images: tuple[tuple[bytes, str], ...] = ()


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in normalized coordinates.

    Attributes
    ----------
    vertices : (V, 3) float64, normalized coordinates (only vertices used by a face).
    faces : (F, 3) int64, indices into ``vertices``, consistently oriented where possible.
    scale : float and offset : (3,) float64, ``normalized = input * scale + offset``.
    centre : (3,) float64, the input bounding-box centre: the conversions compute
        ``(input - centre) * scale + 0.5`` so that large coordinates keep their digits.
    input_to_mesh : (V_in,) int64, for each vertex of the input its vertex in ``vertices``, or
        ``-1`` for an input vertex no face uses (dropped, as the original does). The input order is
        the file's for OBJ, trimesh's order for the other formats (a glTF scene: its meshes
        concatenated in scene-graph order).
    source : str, where the mesh came from (a path or ``"<arrays>"``).
    diagnostics : dict, JSON-serialisable: components, boundary / non-manifold edges, what was
        repaired (see :func:`mesh_from_arrays`).
    appearance : :class:`Appearance` of the input (texture coordinates, normals, materials), or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    scale: float
    offset: np.ndarray
    input_to_mesh: np.ndarray
    source: str = "<arrays>"
    diagnostics: dict[str, Any] = field(default_factory=dict)
    _input_dropped: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    centre: np.ndarray | None = None
    _input_kept: np.ndarray | None = field(default=None, repr=False)
    appearance: Appearance | None = field(default=None, repr=False)
    _input_all: np.ndarray | None = field(default=None, repr=False)
    _input_faces: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.centre is None:  # built from scale and offset only
            object.__setattr__(self, "centre", (0.5 - np.asarray(self.offset, np.float64)) / self.scale)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def to_input(self, points: np.ndarray) -> np.ndarray:
        """Normalized -> input coordinates, any (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - 0.5) / self.scale + self.centre

    def to_normalized(self, points: np.ndarray) -> np.ndarray:
        """Input -> normalized coordinates, any (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - self.centre) * self.scale + 0.5

    @property
    def input_vertices(self) -> np.ndarray:
        """(V, 3) the mesh vertices in input coordinates (the input's own numbers where known)."""
        return self.to_input(self.vertices) if self._input_kept is None else self._input_kept.copy()

    def to_input_order(self, values: np.ndarray, fill: float | str = np.nan) -> np.ndarray:
        """Per-vertex values (V, ...) -> (V_in, ...) in the input's vertex order.

        Welded duplicates share a value. Input vertices no face uses (dropped) get ``fill``: a
        number, or ``"nearest"`` for the value of the nearest kept vertex.
        """
        values = np.asarray(values)
        if len(values) != self.n_vertices:
            raise ValueError(f"expected {self.n_vertices} per-vertex values, got {len(values)}")
        index = self.input_to_mesh
        dropped = index < 0
        if isinstance(fill, str):
            if fill != "nearest":
                raise ValueError(f"fill must be a number or 'nearest', got {fill!r}")
            if dropped.any():
                index = index.copy()
                index[dropped] = cKDTree(self.input_vertices).query(self._input_dropped)[1]
            return values[index]
        dtype = np.result_type(values.dtype, np.asarray(fill).dtype)
        out = np.full((len(index),) + values.shape[1:], fill, dtype=dtype)
        out[~dropped] = values[index[~dropped]]
        return out

    @property
    def input_arrays(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(V_in (n, 3), F_in (m, 3))``, the arrays the mesh was prepared from (None if unknown):
        :func:`mesh_from_arrays` on them gives this mesh again."""
        if self._input_all is None or self._input_faces is None:
            return None
        return self._input_all.copy(), self._input_faces.copy()

    def to_trimesh(self, input_coordinates: bool = False):
        """A ``trimesh.Trimesh`` of this mesh (normalized, or input coordinates), not processed."""
        V = self.input_vertices if input_coordinates else self.vertices
        return _trimesh().Trimesh(vertices=V.copy(), faces=self.faces.copy(), process=False)


# --------------------------------------------------------------------------------------------- reading
def read_obj(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Read an OBJ file's ``v`` and ``f`` lines (nothing else), as they are.

    Returns ``(V (n, 3) float64 in file order, F (m, 3) int64 fan-triangulated faces, info)``;
    ``info`` counts ``polygons_triangulated`` and ``faces_skipped`` (fewer than 3 corners).
    Raises :class:`MeshError` naming the file (and line) when it cannot be read or parsed.
    """
    V, F, info, _ = _parse_obj(Path(path), False)
    return V, F, info


def _parse_obj(path: Path, corners: bool):
    """:func:`read_obj`, plus (when ``corners``) the look: ``{"vt" (n, 2), "vn" (n, 3), "corner"
    (m, 3, 2) vt / vn index per triangle corner (-1 none), "material" (m,) index into "mtl_names",
    "mtl_names", "mtllib"}``."""
    try:
        text = path.read_bytes().decode("utf-8-sig", errors="replace")  # a BOM is not part of line 1
    except OSError as e:
        raise MeshError(f"{path}: cannot read ({e.strerror})") from None
    fast = _parse_plain_obj(text, corners)
    if fast is not None:
        return fast
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    vt: list[list[float]] = []
    vn: list[list[float]] = []
    tri_corners: list[tuple] = []
    tri_mat: list[int] = []
    mtl_names: dict[str, int] = {}
    mtllib: list[str] = []
    current = -1
    polygons = skipped = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "v":
            try:
                verts.append([float(t) for t in tok[1:4]])
            except ValueError:
                raise MeshError(f"{path}: line {lineno}: bad vertex {line.strip()[:60]!r}") from None
            if len(verts[-1]) != 3:
                raise MeshError(f"{path}: line {lineno}: a vertex needs 3 coordinates")
        elif tok[0] == "f":
            idx = []
            extra = []
            n = len(verts)
            for t in tok[1:]:
                parts = t.split("/")
                try:
                    i = int(parts[0])
                    if corners:  # the look is best effort: a bad vt / vn index is no vt / vn
                        extra.append(tuple(_obj_ref(parts, k, len(lst)) for k, lst in ((1, vt), (2, vn))))
                except ValueError:
                    raise MeshError(f"{path}: line {lineno}: bad face {line.strip()[:60]!r}") from None
                i = i - 1 if i > 0 else n + i  # OBJ is 1-based; negative = relative to the end
                if not 0 <= i < n:
                    raise MeshError(f"{path}: line {lineno}: face index {t} out of range (1..{n})")
                idx.append(i)
            if len(idx) < 3:
                skipped += 1
                continue
            polygons += len(idx) > 3
            # Fan triangulation (a0, a[j-1], a[j]), as the original reader does.
            tris.extend((idx[0], idx[j - 1], idx[j]) for j in range(2, len(idx)))
            if corners:
                tri_corners.extend((extra[0], extra[j - 1], extra[j]) for j in range(2, len(idx)))
                tri_mat.extend([current] * (len(idx) - 2))
        elif corners and tok[0] in ("vt", "vn"):
            k = 2 if tok[0] == "vt" else 3
            try:
                val = [float(t) for t in tok[1 : 1 + k]]
            except ValueError:
                val = []
            (vt if k == 2 else vn).append((val + [0.0] * k)[:k])
        elif corners and tok[0] == "usemtl":
            name = line.strip()[6:].strip()
            current = mtl_names.setdefault(name, len(mtl_names))
        elif corners and tok[0] == "mtllib":
            mtllib.append(line.strip()[6:].strip())
    V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    F = np.array(tris, dtype=np.int64).reshape(-1, 3)
    info = {"polygons_triangulated": polygons, "faces_skipped": skipped}
    look = None
    if corners:
        look = {
            "vt": np.array(vt, dtype=np.float64).reshape(-1, 2),
            "vn": np.array(vn, dtype=np.float64).reshape(-1, 3),
            "corner": np.array(tri_corners, dtype=np.int64).reshape(-1, 3, 2),
            "material": np.array(tri_mat, dtype=np.int64),
            "mtl_names": list(mtl_names),
            "mtllib": mtllib,
        }
    return V, F, info, look


def _parse_plain_obj(text: str, corners: bool):
    """:func:`_parse_obj` for the plainest OBJ (only ``v x y z`` lines, then only ``f a b c`` lines
    with positive indices, comments, ``o`` / ``g`` / ``s``), vectorised: the same result ~10x
    faster on big meshes. None for anything else (the general parser then reads it)."""
    lines = text.splitlines()
    vl, fl = [], []
    for line in lines:
        head = line[:2]
        if head == "v ":
            if fl:
                return None  # a vertex after a face: the general parser's order rules apply
            vl.append(line)
        elif head == "f ":
            fl.append(line)
        elif line and line[0] not in "#ogs" and line.strip():
            return None
    V = _plain_numbers(vl, np.float64)
    F = _plain_numbers(fl, np.int64)
    if V is None or F is None:
        return None
    F -= 1
    if len(F) and (F.min() < 0 or F.max() >= len(V)):
        return None
    info = {"polygons_triangulated": 0, "faces_skipped": 0}
    look = None
    if corners:
        look = {
            "vt": np.zeros((0, 2)), "vn": np.zeros((0, 3)), "corner": np.full((len(F), 3, 2), -1, np.int64),
            "material": np.full(len(F), -1, np.int64), "mtl_names": [], "mtllib": [],
        }
    return V, F, info, look


def _plain_numbers(lines: list[str], dtype) -> np.ndarray | None:
    """``(n, 3)`` numbers of lines ``"x a b c"`` (single spaces, exactly three numbers), or None."""
    block = "\n".join([line[2:] for line in lines])
    if "  " in block or "\t" in block or any(line.count(" ") != 3 for line in lines):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a token numpy cannot read ends the parse with a warning
        try:
            a = np.fromstring(block, dtype=dtype, sep=" ") if lines else np.zeros(0, dtype)
        except (ValueError, DeprecationWarning):
            return None
    return a.reshape(-1, 3) if len(a) == 3 * len(lines) else None


def _obj_ref(parts: list[str], k: int, n: int) -> int:
    """The 0-based index in ``parts[k]`` of a face corner ``v/vt/vn`` (-1 if absent or out of range)."""
    try:
        i = int(parts[k])
    except (IndexError, ValueError):
        return -1
    i = i - 1 if i > 0 else n + i
    return i if 0 <= i < n else -1


def _gltf_document(path: Path) -> tuple[dict[str, Any], bytes | None]:
    """The JSON of a .gltf / .glb file and the GLB's binary chunk (None for .gltf)."""
    data = path.read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data.decode("utf-8")), None
    _, _, length = struct.unpack_from("<4sII", data, 0)
    pos, doc, blob = 12, None, None
    while pos + 8 <= min(length, len(data)):
        size, kind = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + size]
        if kind == 0x4E4F534A:  # "JSON"
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == 0x004E4942 and blob is None:  # "BIN"
            blob = chunk
        pos += 8 + size
    if doc is None:
        raise ValueError("no JSON chunk")
    return doc, blob


def _gltf_placements(path: Path) -> tuple[dict[int, np.ndarray], dict[str, int]]:
    """Bind-pose placements (4, 4) of the glTF mesh nodes that a skin moves, and trimesh's node names.

    A skinned mesh node goes to ``C = W_j @ IBM_j`` (joint rest world matrix times inverse bind
    matrix), shared by every joint whose rest pose is its bind pose; when fewer than half the joints
    agree, the skin's root joint decides. An unskinned mesh riding on a joint (a rigid part) moves
    with that joint from its rest to its bind pose. Other nodes keep their node transform.
    Returns ``({node index: placement}, {trimesh frame name: node index})``.
    """
    doc, blob = _gltf_document(path)
    nodes = doc.get("nodes", [])
    skins = doc.get("skins", [])
    # trimesh's loader names scene-graph frames like this (replayed to find the nodes again).
    frames: dict[str, int] = {}
    counts: dict[str | None, int] = {}
    for i, n in enumerate(nodes):
        frames[_trimesh().util.unique_name(n.get("name", str(i)), frames, counts=counts)] = i
    if not skins:
        return {}, frames
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}

    def local(n: dict[str, Any]) -> np.ndarray:
        if "matrix" in n:
            return np.asarray(n["matrix"], dtype=np.float64).reshape(4, 4).T
        T = np.eye(4)
        T[:3, 3] = n.get("translation", [0.0, 0.0, 0.0])
        x, y, z, w = n.get("rotation", [0.0, 0.0, 0.0, 1.0])
        R = np.eye(4)
        R[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        return T @ R @ np.diag(list(n.get("scale", [1.0, 1.0, 1.0])) + [1.0])

    world_cache: dict[int, np.ndarray] = {}

    def world(i: int) -> np.ndarray:
        chain = [i]
        while chain[-1] in parent and chain[-1] not in world_cache:
            chain.append(parent[chain[-1]])
            if len(chain) > len(nodes) + 1:
                raise ValueError("the node hierarchy has a cycle")
        M = world_cache.get(chain[-1], None)
        if M is None:
            M = local(nodes[chain[-1]])
            world_cache[chain[-1]] = M
        for k in reversed(chain[:-1]):
            M = M @ local(nodes[k])
            world_cache[k] = M
        return world_cache[i]

    def buffer(i: int) -> bytes:
        uri = doc["buffers"][i].get("uri")
        if uri is None:
            if blob is None:
                raise ValueError("a buffer without uri outside a GLB")
            return blob
        if uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        return (path.parent / uri).read_bytes()

    def matrices(acc_index: int) -> np.ndarray:
        acc = doc["accessors"][acc_index]
        if acc.get("componentType") != 5126 or acc.get("type") != "MAT4":
            raise ValueError("inverse bind matrices must be float32 MAT4")
        view = doc["bufferViews"][acc["bufferView"]]
        data = buffer(view["buffer"])
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride", 64)
        rows = [np.frombuffer(data, np.float32, 16, start + k * stride) for k in range(acc["count"])]
        return np.array(rows, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)

    placement_of_skin, bind_of_joint = [], {}
    for skin in skins:
        joints = list(skin.get("joints", []))
        if not joints:
            placement_of_skin.append(None)
            continue
        ibm = matrices(skin["inverseBindMatrices"]) if "inverseBindMatrices" in skin else None
        inv_bind = [ibm[k] if ibm is not None else np.eye(4) for k in range(len(joints))]
        C = np.array([world(j) @ inv_bind[k] for k, j in enumerate(joints)])
        tol = 1e-5 * max(1.0, float(np.abs(C).max()))
        agree = np.array([(np.abs(C - C[k]).max(axis=(1, 2)) <= tol).sum() for k in range(len(C))])
        best = int(np.argmax(agree))
        if agree[best] * 2 < len(C):
            jset = set(joints)
            roots = [k for k, j in enumerate(joints) if parent.get(j) not in jset]
            best = roots[0] if roots else 0
        placement_of_skin.append(C[best])
        for k, j in enumerate(joints):
            bind_of_joint.setdefault(j, C[best] @ np.linalg.inv(inv_bind[k]))  # the joint's bind world
    placements = {}
    for i, n in enumerate(nodes):
        if "mesh" not in n:
            continue
        if "skin" in n and placement_of_skin[n["skin"]] is not None:
            placements[i] = placement_of_skin[n["skin"]]
            continue
        a = parent.get(i)
        while a is not None and a not in bind_of_joint:
            a = parent.get(a)
        if a is not None:  # a rigid part riding on joint a
            placements[i] = bind_of_joint[a] @ np.linalg.inv(world(a)) @ world(i)
    return placements, frames


def _merge_scene(scene, path: Path, diag: dict[str, Any], look: list | None = None):
    """One (V, F) from every triangle geometry of a trimesh Scene, in world coordinates.

    With ``look`` (a list), the glTF file's appearance (:class:`Appearance` or None) is appended to it.
    """
    placements: dict[int, np.ndarray] = {}
    frames: dict[str, int] = {}
    gltf = path.suffix.lower() in (".glb", ".gltf")
    if gltf:
        try:
            placements, frames = _gltf_placements(path)
        except Exception as e:  # a skin we cannot interpret: fall back to the node transforms
            diag["skin_placement_error"] = f"{type(e).__name__}: {e}"
    parents = scene.graph.transforms.parents
    Vs, Fs, parts = [], [], []
    n_placed = n_other = 0
    offset = 0
    for node in scene.graph.nodes_geometry:
        T, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, _trimesh().Trimesh) or len(geom.faces) == 0:
            n_other += 1
            continue
        gltf_node = frames.get(node, frames.get(parents.get(node)))
        if gltf_node in placements:
            T = placements[gltf_node]
            n_placed += 1
        V = np.asarray(geom.vertices, dtype=np.float64)
        F = np.asarray(geom.faces, dtype=np.int64)
        T = np.asarray(T, dtype=np.float64)
        V = V @ T[:3, :3].T + T[:3, 3]
        if np.linalg.det(T[:3, :3]) < 0:  # a mirroring transform turns the faces inside out
            F = F[:, ::-1]
        Vs.append(V)
        Fs.append(F + offset)
        parts.append((geom_name, geom, T[:3, :3]))
        offset += len(V)
    diag["scene_geometries"] = len(Vs)
    if n_placed:
        diag["geometries_placed_by_skin"] = n_placed
    if n_other:
        diag["non_triangle_geometries_ignored"] = n_other
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    V, F = np.concatenate(Vs), np.concatenate(Fs)
    if look is not None and gltf:
        try:
            look.append(_gltf_appearance(path, parts, F))
        except Exception as e:  # the look is best effort: the geometry rigs without it
            diag["appearance_error"] = f"{type(e).__name__}: {e}"
    return V, F


# ----------------------------------------------------------------------------------------- appearance
_MIME = {"PNG": "image/png", "JPEG": "image/jpeg"}


def _image(data: bytes) -> tuple[bytes, str] | None:
    """``(bytes, mime)`` for an encoded image: PNG and JPEG as they are, others re-encoded as PNG."""
    try:
        im = Image.open(io.BytesIO(data))
        if im.format in _MIME:
            return data, _MIME[im.format]
        buf = io.BytesIO()
        im.convert("RGBA").save(buf, format="PNG")
        return buf.getvalue(), "image/png"
    except Exception:  # an unreadable image: the material keeps its colour
        return None


def _canonical(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct corner keys (n, k) numbered by first use: ``(keys (Va, k), faces (F, 3))``."""
    uniq, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return uniq[order], rank[inv.reshape(-1)].reshape(-1, 3)


def _texture_infos(obj, fn) -> None:
    """Call ``fn(info)`` on every glTF textureInfo (a dict under a key ending in ``Texture``) in a
    material; an info for which ``fn`` returns False is removed."""
    if isinstance(obj, dict):
        for k in list(obj):
            v = obj[k]
            if k.endswith("Texture") and isinstance(v, dict):
                if not fn(v):
                    del obj[k]
            else:
                _texture_infos(v, fn)
    elif isinstance(obj, list):
        for v in obj:
            _texture_infos(v, fn)


class _Looks:
    """Collects the materials, textures, samplers and images that an :class:`Appearance` keeps."""

    def __init__(self):
        self.materials: list[dict] = []
        self.textures: list[dict] = []
        self.samplers: list[dict] = []
        self.images: list[tuple[bytes, str]] = []
        self.index: dict[tuple, int] = {}

    def _once(self, key, make) -> int | None:
        if key not in self.index:
            self.index[key] = make()
        return self.index[key]

    def image(self, key, read) -> int | None:
        def make():
            got = _image(read())
            if got is None:
                return None
            self.images.append(got)
            return len(self.images) - 1

        return self._once(("image", key), make)

    def add(self, kind: str, value: dict, key=None) -> int:
        lst = getattr(self, kind)
        if key is None:
            lst.append(value)
            return len(lst) - 1
        return self._once((kind, key), lambda: (lst.append(value), len(lst) - 1)[1])

    def appearance(self, vertex, faces, material, uv, normal) -> Appearance:
        return Appearance(
            vertex, faces, material, uv, normal,
            tuple(self.materials), tuple(self.textures), tuple(self.samplers), tuple(self.images),
        )


def _gltf_appearance(path: Path, parts: list, F: np.ndarray) -> Appearance | None:
    """The look of the glTF geometries merged into ``F`` (same order): their TEXCOORD_0, NORMAL and
    materials, with the file's material, texture, sampler and image objects copied as they are
    (``texCoord`` set to 0: only TEXCOORD_0 is kept)."""
    doc, blob = _gltf_document(path)
    prim_of: dict[str, tuple[int, int]] = {}
    counts: dict[str | None, int] = {}
    for mi, m in enumerate(doc.get("meshes", [])):  # trimesh's geometry names, replayed
        for pi, prim in enumerate(m.get("primitives", [])):
            name = _trimesh().util.unique_name(m.get("name", "GLTF"), prim_of, counts=counts)
            if prim.get("mode", 4) in (0, 1, 4, 5):
                prim_of[name] = (mi, pi)
    looks = _Looks()

    def texture(t: int) -> int | None:
        tex = doc["textures"][t]
        src = tex.get("source")
        if src is None:
            return None
        img = looks.image(src, lambda: _gltf_bytes(doc, blob, path, doc["images"][src]))
        if img is None:
            return None
        new = {"source": img}
        if "sampler" in tex:
            new["sampler"] = looks.add("samplers", dict(doc["samplers"][tex["sampler"]]), tex["sampler"])
        return looks.add("textures", new, t)

    def material(k: int) -> int:
        def make():
            mat = json.loads(json.dumps(doc["materials"][k]))

            def remap(info):
                new = texture(info["index"]) if "index" in info else None
                info["index"] = new
                info.pop("texCoord", None)
                return new is not None

            _texture_infos(mat, remap)
            looks.materials.append(mat)
            return len(looks.materials) - 1

        return looks._once(("material", k), make)

    uvs, normals, mats = [], [], []
    any_uv = any_material = False
    all_normals = True
    for name, geom, R in parts:
        n = len(geom.vertices)
        mi_pi = prim_of.get(name)
        prim = doc["meshes"][mi_pi[0]]["primitives"][mi_pi[1]] if mi_pi else {}
        attrs = prim.get("attributes", {})
        uv = getattr(geom.visual, "uv", None)
        if "TEXCOORD_0" in attrs and uv is not None and len(uv) == n:
            uv = np.array(uv, dtype=np.float64)
            uv[:, 1] = 1.0 - uv[:, 1]  # trimesh flips v to OBJ's convention; back to glTF's
            any_uv = True
        else:
            uv = np.zeros((n, 2))
        uvs.append(uv)
        if "NORMAL" in attrs and all_normals:
            nrm = np.asarray(geom.vertex_normals, dtype=np.float64) @ np.linalg.inv(R)  # inverse transpose
            normals.append(nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20))
        else:
            all_normals = False
        k = material(prim["material"]) if "material" in prim and doc.get("materials") else -1
        any_material |= k >= 0
        mats.append(np.full(len(geom.faces), k, np.int64))
    if not (any_uv or any_material or all_normals):
        return None
    keys, faces = _canonical(F.reshape(-1, 1))
    vertex = keys[:, 0]
    uv = np.concatenate(uvs)[vertex] if any_uv else None
    normal = np.concatenate(normals)[vertex] if all_normals else None
    return looks.appearance(vertex, faces, np.concatenate(mats), uv, normal)


def _gltf_bytes(doc: dict[str, Any], blob: bytes | None, path: Path, image: dict[str, Any]) -> bytes:
    """The encoded bytes of a glTF image (a buffer view, a data URI or a file beside ``path``)."""
    if "bufferView" in image:
        view = doc["bufferViews"][image["bufferView"]]
        uri = doc["buffers"][view["buffer"]].get("uri")
        data = blob if uri is None else _uri_bytes(uri, path)
        start = view.get("byteOffset", 0)
        return bytes(data[start : start + view["byteLength"]])
    return _uri_bytes(image["uri"], path)


def _uri_bytes(uri: str, path: Path) -> bytes:
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    return (path.parent / unquote(uri)).read_bytes()


def _read_mtl(files: list[Path]) -> dict[str, dict[str, Any]]:
    """``{material name: {"Kd", "d", "Ns", "map_Kd"}}`` from MTL files (unreadable ones are skipped)."""
    out: dict[str, dict[str, Any]] = {}
    for f in files:
        try:
            text = f.read_text(errors="replace")
        except OSError:
            continue
        cur: dict[str, Any] | None = None
        for line in text.splitlines():
            tok = line.split()
            if not tok:
                continue
            try:
                if tok[0] == "newmtl":
                    cur = out.setdefault(line.strip()[6:].strip(), {"dir": f.parent})
                elif cur is None:
                    continue
                elif tok[0] == "Kd":
                    cur["Kd"] = [float(t) for t in tok[1:4]]
                elif tok[0] in ("d", "Tr"):
                    d = float(tok[-1])
                    cur["d"] = d if tok[0] == "d" else 1.0 - d
                elif tok[0] == "Ns":
                    cur["Ns"] = float(tok[1])
                elif tok[0] == "map_Kd":
                    cur["map_Kd"] = tok[1:]
            except (ValueError, IndexError):
                continue
    return out


def _obj_map(mtl: dict[str, Any]) -> Path | None:
    """The image file of a ``map_Kd`` statement (options such as ``-s u v w`` before the name)."""
    tok = mtl.get("map_Kd")
    if not tok:
        return None
    for k in range(len(tok)):  # the longest tail that names a file (names may contain spaces)
        cand = mtl["dir"] / " ".join(tok[k:]).replace("\\", "/")
        if cand.is_file():
            return cand
    return None


def _obj_appearance(path: Path, F: np.ndarray, look: dict[str, Any]) -> Appearance | None:
    """The look of an OBJ: its ``vt`` / ``vn`` per corner and ``usemtl`` materials from its MTL files
    (``Kd``, ``d``, ``Ns`` and the ``map_Kd`` base-colour image)."""
    corner, names = look["corner"], look["mtl_names"]
    has_uv = len(look["vt"]) > 0 and (corner[..., 0] >= 0).any()
    has_n = len(look["vn"]) > 0 and (corner[..., 1] >= 0).all()
    if not (has_uv or has_n or names) or len(corner) != len(F):
        return None
    mtl = _read_mtl([path.parent / m for m in look["mtllib"]])
    looks = _Looks()
    for name in names:
        m = mtl.get(name, {})
        d = float(np.clip(m.get("d", 1.0), 0.0, 1.0))
        rough = 1.0 - np.sqrt(np.clip(m.get("Ns", 0.0), 0.0, 1000.0) / 1000.0)
        pbr: dict[str, Any] = {"metallicFactor": 0.0, "roughnessFactor": float(rough)}
        image = _obj_map(m) if has_uv else None
        img = looks.image(str(image), image.read_bytes) if image is not None else None
        if img is not None:  # the map replaces Kd, as in Blender's OBJ importer
            pbr["baseColorFactor"] = [1.0, 1.0, 1.0, d]
            pbr["baseColorTexture"] = {"index": looks.add("textures", {"source": img}, img)}
        else:
            kd = (list(m.get("Kd", [0.8, 0.8, 0.8])) + [0.8] * 3)[:3]
            pbr["baseColorFactor"] = [float(np.clip(c, 0.0, 1.0)) for c in kd] + [d]
        mat = {"name": name, "pbrMetallicRoughness": pbr}
        if d < 1.0:
            mat["alphaMode"] = "BLEND"
        looks.materials.append(mat)
    keys, faces = _canonical(np.concatenate([F[..., None], corner], axis=2).reshape(-1, 3))
    uv = None
    if has_uv:
        uv = np.where(keys[:, 1:2] >= 0, look["vt"][np.maximum(keys[:, 1], 0)], 0.0)
        uv[:, 1] = 1.0 - uv[:, 1]  # OBJ's origin is the image's bottom left, glTF's its top left
    normal = None
    if has_n:
        normal = look["vn"][keys[:, 2]]
        normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
    return looks.appearance(keys[:, 0], faces, look["material"], uv, normal)


def write_obj(path: str | Path, mesh: Mesh) -> Path:
    """Write the arrays ``mesh`` was prepared from (its input, exactly: 17 significant digits) as
    OBJ, with its appearance's ``vt`` / ``vn`` per corner and ``usemtl material_K`` (K the index
    of the material) groups, so that :func:`load_mesh` gives the same mesh and corners back.

    A mesh without input arrays is written as its kept vertices (input coordinates) and faces.
    """
    path = Path(path)
    arrays = mesh.input_arrays
    V, F = arrays if arrays is not None else (mesh.input_vertices, mesh.faces)
    a = mesh.appearance if arrays is not None else None
    buf = io.StringIO()
    buf.write("# written by rigjax: the input mesh of a rig\n")
    _write_rows(buf, V, fmt="v %.17g %.17g %.17g")
    if a is None:
        _write_rows(buf, F + 1, fmt="f %d %d %d")
    else:
        if a.uv is not None:
            _write_rows(buf, np.c_[a.uv[:, 0], 1.0 - a.uv[:, 1]], fmt="vt %.17g %.17g")
        if a.normal is not None:
            _write_rows(buf, a.normal, fmt="vn %.17g %.17g %.17g")
        vi = F + 1
        ai = a.faces + 1
        if a.uv is not None and a.normal is not None:
            cols, fmt = np.stack([vi, ai, ai], 2).reshape(-1, 9), "f" + " %d/%d/%d" * 3
        elif a.uv is not None:
            cols, fmt = np.stack([vi, ai], 2).reshape(-1, 6), "f" + " %d/%d" * 3
        elif a.normal is not None:
            cols, fmt = np.stack([vi, ai], 2).reshape(-1, 6), "f" + " %d//%d" * 3
        else:
            cols, fmt = vi, "f %d %d %d"
        cuts = np.flatnonzero(np.diff(a.material)) + 1
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(F)], strict=True):
            k = int(a.material[lo])
            buf.write(f"usemtl material_{k}\n" if k >= 0 else "usemtl none\n")
            _write_rows(buf, cols[lo:hi], fmt=fmt)
    path.write_text(buf.getvalue())
    return path


def _write_rows(buf, X: np.ndarray, fmt: str, chunk: int = 65536) -> None:
    """``np.savetxt(buf, X, fmt=fmt)`` (the same text), ~5x faster: one ``%`` per chunk of rows."""
    for i in range(0, len(X), chunk):
        part = X[i : i + chunk]
        buf.write(("\n".join([fmt] * len(part)) + "\n") % tuple(part.ravel().tolist()))


def _read(path: Path, look: list | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(V, F, diagnostics) of a mesh file; with ``look`` (a list) its :class:`Appearance` (or None)
    is appended to it."""
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if path.is_dir():
        raise MeshError(f"{path}: is a directory, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(
            f"{path}: unsupported format {path.suffix or '(no extension)'!r} "
            f"(use {', '.join(SUPPORTED_SUFFIXES)})"
        )
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: empty file")
    if suffix == ".obj":
        V, F, info, corners = _parse_obj(path, look is not None)
        if look is not None:
            try:
                look.append(_obj_appearance(path, F, corners))
            except Exception as e:  # the look is best effort: the geometry rigs without it
                info["appearance_error"] = f"{type(e).__name__}: {e}"
        return V, F, info

    diag: dict[str, Any] = {}
    try:
        trimesh = _trimesh()
        loaded = trimesh.load(str(path), file_type=suffix[1:], process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types for corrupt files
        msg = " ".join(str(e).split())[:120]
        raise MeshError(f"{path}: cannot read {suffix[1:].upper()} ({type(e).__name__}: {msg})") from None
    try:
        if isinstance(loaded, trimesh.Scene):
            V, F = _merge_scene(loaded, path, diag, look)
        elif isinstance(loaded, trimesh.Trimesh):
            V, F = np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64)
        else:
            n = len(getattr(loaded, "vertices", ()))
            raise MeshError(f"{path}: contains no triangles ({type(loaded).__name__} with {n} points)")
    except MeshError:
        raise
    except Exception as e:
        raise MeshError(f"{path}: cannot merge the file's meshes ({type(e).__name__}: {e})") from None
    return V.reshape(-1, 3), F.reshape(-1, 3), diag


def load_mesh(path: str | Path, params: NormalizeParams | None = None) -> Mesh:
    """Read a mesh file (OBJ, OFF, PLY, STL, GLB/glTF) and prepare it (:func:`mesh_from_arrays`).

    The input's look is kept in ``Mesh.appearance`` where there is one: glTF texture coordinates,
    normals and materials (with their images); OBJ ``vt`` / ``vn`` and ``usemtl`` materials from
    its MTL files (colour, opacity and the ``map_Kd`` image).

    Parameters
    ----------
    path : the file; it is only read.
    params : NormalizeParams, default ``default_options().normalize``.

    Raises
    ------
    MeshError : one line naming the file and the problem (missing, unreadable, empty, non-finite,
        zero extent...).
    """
    path = Path(path)
    look: list = []
    V, F, diag = _read(path, look)
    return mesh_from_arrays(
        V, F, source=str(path), params=params, appearance=look[0] if look else None, _read_diag=diag
    )


# ---------------------------------------------------------------------------------------- preparation
def _weld(V: np.ndarray, tol: float) -> np.ndarray:
    """For each vertex the index of its representative (first occurrence within ``tol``), (V,) int64."""
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    rep = first[inverse.reshape(-1)]
    if tol > 0 and len(first) > 1:
        U = np.sort(first)
        pairs = cKDTree(V[U]).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            A = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(U), len(U)))
            _, label = connected_components(A, directed=False)
            lowest = np.full(label.max() + 1, len(U))
            np.minimum.at(lowest, label, np.arange(len(U)))
            remap = np.empty(len(V), np.int64)
            remap[U] = U[lowest[label]]
            rep = remap[rep]
    return rep.astype(np.int64)


def _parity(F: np.ndarray) -> np.ndarray:
    """(F,) bool, whether each face lists its vertices as an even rotation of (min, mid, max)."""
    key = np.sort(F, axis=1)
    rot = np.argmin(F, axis=1)
    G0 = np.take_along_axis(F, np.stack([rot, (rot + 1) % 3, (rot + 2) % 3], 1), 1)
    return G0[:, 1] == key[:, 1]


def _clean_faces(F: np.ndarray, V: np.ndarray, area_tol: float) -> tuple[np.ndarray, dict[str, int]]:
    """Drop collapsed / zero-area faces, repeated faces, and opposite pairs (an internal membrane)."""
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    zero = ~rep & (area2 <= area_tol)
    keep = ~rep & ~zero
    idx = np.flatnonzero(keep)
    G = F[idx]
    # Orientation-independent key (sorted triple) and orientation (even/odd rotation of the sorted one).
    key = np.sort(G, axis=1)
    orient = _parity(G)
    # Group ids of the sorted triples, numbered in lexicographic order as np.unique(axis=0) does
    # (which is ~10x slower on big meshes).
    order = np.lexsort(key.T[::-1])
    new_row = np.ones(len(G), bool)
    new_row[1:] = (key[order[1:]] != key[order[:-1]]).any(axis=1)
    group = np.empty(len(G), np.int64)
    group[order] = np.cumsum(new_row) - 1
    cls = group * 2 + orient
    _, first = np.unique(cls, return_index=True)
    repeated = np.ones(len(G), bool)
    repeated[first] = False  # the later copies of the same oriented face
    has = np.zeros((group.max() + 1 if len(group) else 0, 2), bool)
    has[group, orient.astype(int)] = True
    opposite = has[group].all(1) & ~repeated  # one face of each orientation left: drop both
    keep[idx[repeated | opposite]] = False
    return F[keep], {
        "collapsed_faces_removed": int(rep.sum()),
        "zero_area_faces_removed": int(zero.sum()),
        "duplicate_faces_removed": int(repeated.sum()),
        "opposite_face_pairs_removed": int(opposite.sum() // 2),
    }


def _edges(F: np.ndarray):
    """Undirected edge ids per face corner, edge list, and use counts."""
    d = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    # One int64 key per edge (lo * n + hi) sorts as the rows do: np.unique(axis=0) is ~10x slower.
    n = int(F.max()) + 1 if len(F) else 1
    s = np.sort(d, axis=1)
    key, inv, counts = np.unique(s[:, 0] * n + s[:, 1], return_inverse=True, return_counts=True)
    e = np.stack([key // n, key % n], axis=1)
    return d, e, inv.reshape(-1), counts


def _components(F: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Vertex-connected components: count and a label per face."""
    r = np.repeat(F[:, 0], 2)
    c = F[:, 1:].ravel()
    A = sp.coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    _, face_label = np.unique(lab[F[:, 0]], return_inverse=True)
    face_label = face_label.reshape(-1)
    return int(face_label.max() + 1) if len(F) else 0, face_label


def _orient(V: np.ndarray, F: np.ndarray, diag: dict[str, Any]) -> np.ndarray:
    """Make the winding consistent (BFS) where it is not, then turn closed inside-out parts outward."""
    d, _, inv, counts = _edges(F)
    # A manifold edge is consistent when its two faces traverse it in opposite directions.
    forward = d[:, 0] < d[:, 1]
    fwd_count = np.bincount(inv, weights=forward, minlength=len(counts))
    bad = (counts == 2) & (fwd_count != 1)
    diag["inconsistent_edges"] = int(bad.sum())
    reoriented = 0
    if bad.any():
        G, _ = igl.bfs_orient(F)
        G = np.asarray(G, dtype=np.int64)
        reoriented = int((_parity(G) != _parity(F)).sum())
        F = G
    diag["faces_reoriented"] = reoriented
    n_comp, label = _components(F, len(V))
    _, _, inv, counts = _edges(F)
    open_edge = counts[inv] != 2  # per corner edge
    open_face = open_edge.reshape(3, -1).any(0)
    closed = np.bincount(label, weights=open_face, minlength=n_comp) == 0
    # Signed volume per component (about the mesh centre; exact for a closed part).
    c = V.mean(0)
    a, b, e = V[F[:, 0]] - c, V[F[:, 1]] - c, V[F[:, 2]] - c
    vol = np.bincount(label, weights=np.einsum("ij,ij->i", a, np.cross(b, e)) / 6.0, minlength=n_comp)
    flip = closed & (vol < 0)
    if flip.any():
        f = flip[label]
        F = F.copy()
        F[f] = F[f][:, ::-1]
    diag["components_flipped"] = int(flip.sum())
    return F


def _overlaps(V: np.ndarray, F: np.ndarray, label: np.ndarray, n_comp: int, limits: tuple[int, int]):
    """Number of components with a vertex inside another part (winding number > 0.5).

    None when skipped (more faces or components than ``limits``).
    """
    if n_comp < 2:
        return 0
    if len(F) > limits[0] or n_comp > limits[1]:
        return None
    w_all = igl.fast_winding_number(V, F, V)
    hit = 0
    for k in range(n_comp):
        Fk = F[label == k]
        vk = np.unique(Fk)
        w_own = igl.fast_winding_number(V, Fk, V[vk])
        hit += bool(np.any(np.abs(w_all[vk] - w_own) > 0.5))
    return hit


def mesh_from_arrays(
    vertices,
    faces,
    source: str = "<arrays>",
    params: NormalizeParams | None = None,
    appearance: Appearance | None = None,
    _read_diag: dict[str, Any] | None = None,
) -> Mesh:
    """Prepare a mesh given as arrays; the arrays are not modified.

    Steps: weld coincident vertices (within ``weld_tolerance`` times the bounding-box diagonal,
    keeping the first occurrence's position), drop collapsed and zero-area faces, repeated faces
    and opposite face pairs (internal membranes, as the original's ``fixDupFaces``), drop vertices
    no face uses (keeping the others' order), make the winding consistent and closed parts face
    outward, normalize.

    Parameters
    ----------
    vertices : (V_in, 3) float, input coordinates.
    faces : (F, 3) int, indices into ``vertices``.
    source : str, named in error messages and kept in ``Mesh.source``.
    params : NormalizeParams, default ``default_options().normalize``.
    appearance : optional :class:`Appearance` over these arrays (``vertex[faces]`` must be ``faces``).

    Returns
    -------
    Mesh, whose ``diagnostics`` holds input counts, repair counts (``welded_vertices``,
    ``collapsed_faces_removed``, ``zero_area_faces_removed``, ``duplicate_faces_removed``,
    ``opposite_face_pairs_removed``, ``unreferenced_vertices``, ``faces_reoriented``,
    ``components_flipped``) and topology (``components``, ``component_faces``, ``closed_components``,
    ``boundary_edges``, ``non_manifold_edges``, ``watertight``, ``overlapping_components``).

    Raises
    ------
    MeshError : no vertices or triangles, bad shapes or indices, non-finite coordinates, zero
        extent, or no triangle left after the repairs.
    """
    p = default_options().normalize if params is None else params
    V = np.array(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if V.size == 0:
        raise MeshError(f"{source}: no vertices")
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{source}: vertices must be an (n, 3) array, got shape {V.shape}")
    if F.size == 0:
        raise MeshError(f"{source}: no triangles")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{source}: faces must be an (m, 3) array of triangles, got shape {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.isfinite(F)) or np.any(F != np.round(F)):
            raise MeshError(f"{source}: face indices must be integers")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{source}: face indices out of range [0, {len(V)})")
    if appearance is not None:
        a = appearance
        ok = a.faces.shape == F.shape and len(a.material) == len(F) and a.vertex.max() < len(V)
        if not ok or not np.array_equal(a.vertex[a.faces], F):
            raise MeshError(f"{source}: the appearance does not describe these faces")
    bad = ~np.isfinite(V).all(1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(f"{source}: {int(bad.sum())} vertices are not finite (first: vertex {first})")
    diag: dict[str, Any] = {"input_vertices": int(len(V)), "input_faces": int(len(F))}
    diag.update(_read_diag or {})
    # Only the vertices some face names count: a stray vertex far away (common in exported files)
    # must not set the weld and area tolerances.
    ref = np.flatnonzero(np.bincount(F.ravel(), minlength=len(V)))  # np.unique(F), in O(F)
    lo, hi = V[ref].min(0), V[ref].max(0)
    with np.errstate(over="ignore"):  # an overflowing size is refused just below
        diagonal = float(np.hypot.reduce(hi - lo))
    if not diagonal > 0:
        raise MeshError(f"{source}: zero extent (all {len(ref)} vertices of the faces coincide)")
    if not _MIN_SIZE <= diagonal <= _MAX_SIZE:  # areas and squared distances would over/underflow
        raise MeshError(
            f"{source}: the mesh is {diagonal:.3g} units across; scale it to within "
            f"[{_MIN_SIZE:g}, {_MAX_SIZE:g}] (the coordinates' squares must stay finite)"
        )

    # 1. Weld, among the referenced vertices; an unreferenced one joins a referenced one within reach.
    tol = float(p.weld_tolerance) * diagonal
    rep = np.full(len(V), -1, np.int64)
    rep[ref] = ref[_weld(V[ref], tol)]
    unref = np.setdiff1d(np.arange(len(V)), ref)
    if len(unref):
        dist, near = cKDTree(V[ref]).query(V[unref], distance_upper_bound=np.nextafter(tol, np.inf))
        hit = np.isfinite(dist)
        rep[unref[hit]] = rep[ref[near[hit]]]
    diag["welded_vertices"] = int(len(ref) - np.count_nonzero(np.bincount(rep[ref], minlength=len(V))))
    # 2. Faces.
    Fw, counts = _clean_faces(rep[F], V, float(p.degenerate_area) * diagonal**2)
    diag.update(counts)
    if len(Fw) == 0:
        raise MeshError(f"{source}: no triangle left after removing degenerate and duplicate faces")
    # 3. Compact: keep the vertices some face uses, in input order.
    used = np.zeros(len(V), bool)
    used[Fw.ravel()] = True
    new_index = np.full(len(V) + 1, -1, np.int64)  # the extra last entry maps rep = -1 to -1
    new_index[: len(V)][used] = np.arange(int(used.sum()))
    input_to_mesh = new_index[rep]
    diag["unreferenced_vertices"] = int((input_to_mesh < 0).sum())
    Vc = V[used]
    Fc = new_index[Fw]
    # 4. Orientation.
    Fc = _orient(Vc, Fc, diag)
    # 5. Normalize (bounding box of the vertices kept, as the original after fixDupFaces).
    lo, hi = Vc.min(0), Vc.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise MeshError(f"{source}: zero extent (the faces' vertices coincide)")
    scale = float(p.longest_side) / extent
    centre = 0.5 * (lo + hi)
    offset = 0.5 - centre * scale
    Vn = (Vc - centre) * scale + 0.5  # the centre first: exact for large offsets
    # 6. Topology.
    limits = (int(p.overlap_check_max_faces), int(p.overlap_check_max_components))
    diag.update(_topology(Vn, Fc, limits))
    return Mesh(
        Vn, Fc, float(scale), offset, input_to_mesh, source, diag, V[input_to_mesh < 0], centre, Vc,
        appearance=appearance, _input_all=V, _input_faces=F,
    )


def _topology(V: np.ndarray, F: np.ndarray, overlap_limits: tuple[int, int]) -> dict[str, Any]:
    """Connected components, boundary and non-manifold edges, overlapping parts."""
    n_comp, label = _components(F, len(V))
    _, _, inv, counts = _edges(F)
    open_face = (counts[inv] != 2).reshape(3, -1).any(0)
    comp_faces = np.bincount(label, minlength=n_comp)
    closed = np.bincount(label, weights=open_face, minlength=n_comp) == 0
    order = np.argsort(-comp_faces, kind="stable")
    return {
        "vertices": int(len(V)),
        "faces": int(len(F)),
        "components": n_comp,
        "component_faces": [int(x) for x in comp_faces[order][:20]],
        "closed_components": int(closed.sum()),
        "boundary_edges": int((counts == 1).sum()),
        "non_manifold_edges": int((counts > 2).sum()),
        "watertight": bool((counts == 2).all()),
        "overlapping_components": _overlaps(V, F, label, n_comp, overlap_limits),
    }
