"""Procedural characters with ground-truth joints, and small test meshes.

:func:`make_biped` and :func:`make_quadruped` build a character from tapered capsules (the convex
hull of two spheres) and spheres, combined by an exact boolean union (manifold3d) into one
watertight, manifold triangle mesh. The convention is Pinocchio's: y up, the character faces +z,
its left side at -x (like ``configs/skeletons/human.toml``, where ``lthigh`` is at negative x).

Every joint of the matching template (``human`` resp. ``quadruped``), in the template's joint
order, sits on a capsule axis endpoint, i.e. at the real centre of the joint, so a rig can be
checked against ``Character.joints``. Units are arbitrary but realistic (a biped of about 1.7).
Defaults are :class:`rigjax.params.ProceduralParams` (``default_options().procedural``); with
``seed=None`` the character is exactly symmetric about x = 0, with a seed its lengths and radii
vary by ``±variation`` (left and right alike, so it stays symmetric). Everything is deterministic
for a given seed.

Small fixtures for tests: :func:`make_sphere`, :func:`make_box`, :func:`make_capsule`,
:func:`make_open_sphere`, :func:`make_two_spheres`, each returning ``(V (n, 3) float64, F (m, 3)
int64)`` with outward-facing triangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import manifold3d as m3
import numpy as np
import trimesh

from .mesh import Mesh, mesh_from_arrays
from .params import NormalizeParams, ProceduralParams, default_options
from .skeleton import load_skeleton

#: Pose name -> arm angle below the horizontal, degrees (biped).
POSES = {"a": 45.0, "t": 0.0}


@dataclass(frozen=True)
class Part:
    """One convex piece: the hull of sphere (a, ra), sphere (b, rb) and the ``extra`` spheres.

    A tapered capsule when ``extra`` is empty, a sphere when also ``a == b``; ``squash_z`` scales
    every sphere along z (a flattened torso).
    """

    name: str
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    ra: float
    rb: float
    squash_z: float = 1.0
    extra: tuple[tuple[tuple[float, float, float], float], ...] = ()


@dataclass(frozen=True, eq=False)
class Character:
    """A procedural character and its ground truth.

    Attributes
    ----------
    vertices : (V, 3) float64 and faces : (F, 3) int64, one watertight manifold mesh (outward).
    joints : (J, 3) float64, ground-truth joint centres, same coordinates as ``vertices``, in the
        joint order of the template ``skeleton``.
    names : tuple of J str, the template's joint names.
    skeleton : str, ``"human"`` or ``"quadruped"``.
    parts : tuple of :class:`Part`, the capsules the mesh is the union of.
    params : dict, the proportions used (after the seeded variation), the pose and the seed.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    names: tuple[str, ...]
    skeleton: str
    parts: tuple[Part, ...] = ()
    params: dict[str, Any] = field(default_factory=dict)

    def joint(self, name: str) -> np.ndarray:
        """(3,) the ground-truth position of one joint."""
        return self.joints[self.names.index(name)]

    def to_mesh(self, params: NormalizeParams | None = None) -> Mesh:
        """The :class:`rigjax.mesh.Mesh` of this character (normalized, like a loaded file;
        ``params`` as for :func:`rigjax.mesh.mesh_from_arrays`)."""
        source = f"<procedural {self.skeleton}>"
        return mesh_from_arrays(self.vertices, self.faces, source=source, params=params)

    def normalized_joints(self, mesh: Mesh | None = None) -> np.ndarray:
        """(J, 3) the ground-truth joints in the normalized coordinates of ``mesh`` (default: own)."""
        mesh = self.to_mesh() if mesh is None else mesh
        return mesh.to_normalized(self.joints)


# ------------------------------------------------------------------------------------------ building
def _sphere(c, r: float, segments: int, squash_z: float = 1.0):
    s = m3.Manifold.sphere(float(r), int(segments))
    if squash_z != 1.0:
        s = s.scale((1.0, 1.0, float(squash_z)))
    return s.translate(tuple(float(x) for x in c))


def _part_solid(p: Part, segments: int):
    spheres = [(p.a, p.ra)] + ([] if np.allclose(p.a, p.b) and p.ra == p.rb else [(p.b, p.rb)])
    spheres += list(p.extra)
    solids = [_sphere(c, r, segments, p.squash_z) for c, r in spheres]
    return solids[0] if len(solids) == 1 else m3.Manifold.batch_hull(solids)


def _mirror_part(p: Part) -> Part:
    def m(v):
        return (-v[0], v[1], v[2])

    name = "r" + p.name[1:] if p.name.startswith("l") else p.name
    return Part(name, m(p.a), m(p.b), p.ra, p.rb, p.squash_z, tuple((m(c), r) for c, r in p.extra))


def _union_symmetric(parts: list[Part], segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Union of the parts and their mirror images, made exactly symmetric about x = 0.

    The union is cut at x = 0, its x <= 0 half mirrored and the halves united, so every vertex has
    its mirror image among the vertices.
    """
    every = parts + [_mirror_part(p) for p in parts if p.name.startswith("l")]
    solid = m3.Manifold.batch_boolean([_part_solid(p, segments) for p in every], m3.OpType.Add)
    half = solid.trim_by_plane((-1.0, 0.0, 0.0), 0.0)  # keep x <= 0
    full = half + half.mirror((1.0, 0.0, 0.0))
    if full.status() != m3.Error.NoError or full.is_empty():
        raise RuntimeError(f"manifold union failed ({full.status()})")
    mesh = full.to_mesh64()
    V = np.array(mesh.vert_properties, dtype=np.float64)[:, :3]
    F = np.array(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    return V, F


def _resolve(
    kind: str, proportions, seed, variation, segments, params: ProceduralParams | None
) -> tuple[dict[str, float], int, float]:
    cfg = default_options().procedural if params is None else params
    base = dict(getattr(cfg, kind))
    unknown = set(proportions or {}) - set(base)
    if unknown:
        raise ValueError(f"unknown {kind} proportions {sorted(unknown)} (known: {sorted(base)})")
    base.update(proportions or {})
    variation = float(cfg.variation if variation is None else variation)
    segments = int(cfg.segments if segments is None else segments)
    if segments < 8:
        raise ValueError(f"segments must be at least 8, got {segments}")
    if seed is not None and variation > 0:
        rng = np.random.default_rng(seed)
        for k in sorted(base):
            factor = 1.0 + variation * rng.uniform(-1.0, 1.0)
            if k.endswith(("_length", "_radius", "_width", "_height", "_rise", "_forward")):
                base[k] = float(base[k]) * factor
    return {k: float(v) for k, v in base.items()}, segments, variation


def _character(kind, skeleton, joints: dict[str, np.ndarray], parts, segments, params):
    names = load_skeleton(skeleton).names
    every = dict(joints)
    for n, p in joints.items():  # the right side mirrors the left
        if n.startswith("l"):
            every["r" + n[1:]] = p * np.array([-1.0, 1.0, 1.0])
    missing = [n for n in names if n not in every]
    if missing:
        raise RuntimeError(f"procedural {kind}: no ground truth for joints {missing}")
    V, F = _union_symmetric(parts, segments)
    J = np.array([every[n] for n in names], dtype=np.float64)
    all_parts = tuple(parts) + tuple(_mirror_part(p) for p in parts if p.name.startswith("l"))
    return Character(V, F, J, tuple(names), skeleton, all_parts, params)


def make_biped(
    proportions: dict[str, float] | None = None,
    *,
    seed: int | None = None,
    variation: float | None = None,
    pose: str | float = "a",
    segments: int | None = None,
    params: ProceduralParams | None = None,
) -> Character:
    """A humanoid with the joints of the ``human`` template as ground truth.

    Parameters
    ----------
    proportions : overrides of ``params.biped`` (lengths and radii, about metres).
    seed : None for the exact default proportions; an int varies every length and radius by a
        factor in ``1 ± variation`` (the same for left and right).
    variation : relative variation with a seed (default ``params.variation``).
    pose : ``"a"`` (arms 45 degrees down, like the template), ``"t"`` (T-pose), or the arm angle
        below the horizontal in degrees.
    segments : circular segments of every sphere (default ``params.segments``); 32 gives a
        few thousand vertices.
    params : ProceduralParams, default ``default_options().procedural``: the default
        proportions (``params.biped``), ``variation`` and ``segments``.

    Returns
    -------
    Character, ``joints`` (18, 3) in ``load_skeleton("human").names`` order.
    """
    p, segments, variation = _resolve("biped", proportions, seed, variation, segments, params)
    angle = POSES[pose.lower()] if isinstance(pose, str) else float(pose)
    if not -10.0 <= angle <= 80.0:
        raise ValueError(f"arm angle {angle} degrees is outside [-10, 80]")
    sq = p["torso_depth"]
    ankle_y = p["ankle_height"]
    knee_y = ankle_y + p["shin_length"]
    hips_y = knee_y + p["thigh_length"]
    shoulders_y = hips_y + p["spine_length"]
    j = {
        "hips": np.array([0.0, hips_y, 0.0]),
        "back": np.array([0.0, hips_y + p["back_fraction"] * p["spine_length"], 0.0]),
        "shoulders": np.array([0.0, shoulders_y, 0.0]),
        "head": np.array([0.0, shoulders_y + p["neck_length"] + p["head_radius"], 0.0]),
        "lthigh": np.array([-p["hip_width"], hips_y, 0.0]),
        "lknee": np.array([-p["knee_width"], knee_y, 0.0]),
        "lankle": np.array([-p["knee_width"], ankle_y, 0.0]),
        "lfoot": np.array([-p["knee_width"], p["toe_radius"], p["foot_length"]]),
        "lshoulder": np.array([-p["shoulder_width"], shoulders_y, 0.0]),
    }
    t = math.radians(angle)
    d = np.array([-math.cos(t), -math.sin(t), 0.0])
    j["lelbow"] = j["lshoulder"] + p["upper_arm_length"] * d
    j["lhand"] = j["lelbow"] + p["forearm_length"] * d
    fingertips = j["lhand"] + p["hand_length"] * d
    cw, chest_y = p["chest_width"], shoulders_y - p["chest_drop"]
    pw = p["pelvis_width"]
    ww = 0.5 * (cw + pw)

    def T(v):
        return tuple(float(x) for x in v)

    by = float(j["back"][1])
    spine_r = 0.5 * sq * min(p["pelvis_radius"], p["waist_radius"], p["chest_radius"])
    parts = [
        # The torso: the hull of pelvis, waist and chest sphere pairs, flattened front to back.
        Part(
            "torso",
            (-pw, hips_y, 0.0),
            (pw, hips_y, 0.0),
            p["pelvis_radius"],
            p["pelvis_radius"],
            sq,
            extra=(
                ((-ww, by, 0.0), p["waist_radius"]),
                ((ww, by, 0.0), p["waist_radius"]),
                ((-cw, chest_y, 0.0), p["chest_radius"]),
                ((cw, chest_y, 0.0), p["chest_radius"]),
            ),
        ),
        # The spine's bones, inside the torso: hips and back are their axis endpoints.
        Part("lowerspine", T(j["hips"]), T(j["back"]), spine_r, spine_r),
        Part("upperspine", T(j["back"]), T(j["shoulders"]), spine_r, p["neck_radius"]),
        Part("neck", T(j["shoulders"]), T(j["head"]), p["neck_radius"], p["neck_radius"]),
        Part("skull", T(j["head"]), T(j["head"]), p["head_radius"], p["head_radius"]),
        Part("lclavicle", T(j["shoulders"]), T(j["lshoulder"]), p["neck_radius"], p["upper_arm_radius"]),
        Part("lupperarm", T(j["lshoulder"]), T(j["lelbow"]), p["upper_arm_radius"], p["elbow_radius"]),
        Part("lforearm", T(j["lelbow"]), T(j["lhand"]), p["elbow_radius"], p["wrist_radius"]),
        Part("lpalm", T(j["lhand"]), T(fingertips), p["hand_radius"], 0.6 * p["hand_radius"]),
        Part("lthighbone", T(j["lthigh"]), T(j["lknee"]), p["thigh_radius"], p["knee_radius"]),
        Part("lshin", T(j["lknee"]), T(j["lankle"]), p["knee_radius"], p["ankle_radius"]),
        Part("lfootbone", T(j["lankle"]), T(j["lfoot"]), p["ankle_radius"], p["toe_radius"]),
    ]
    params = dict(p, pose=angle, seed=seed, variation=variation, segments=segments)
    return _character("biped", "human", j, parts, segments, params)


def make_quadruped(
    proportions: dict[str, float] | None = None,
    *,
    seed: int | None = None,
    variation: float | None = None,
    segments: int | None = None,
    params: ProceduralParams | None = None,
) -> Character:
    """A four-legged animal with the joints of the ``quadruped`` template as ground truth.

    Parameters
    ----------
    proportions : overrides of ``params.quadruped`` (lengths and radii; body length about 1).
    seed, variation, segments, params : as for :func:`make_biped`.

    Returns
    -------
    Character, ``joints`` (18, 3) in ``load_skeleton("quadruped").names`` order.
    """
    p, segments, variation = _resolve("quadruped", proportions, seed, variation, segments, params)
    y = p["leg_length"]
    hz, sz = -0.5 * p["body_length"], 0.5 * p["body_length"]
    neck = np.array([0.0, y + p["neck_rise"], sz + p["neck_forward"]])
    j = {
        "shoulders": np.array([0.0, y, sz]),
        "back": np.array([0.0, y, hz + p["back_fraction"] * p["body_length"]]),
        "hips": np.array([0.0, y, hz]),
        "neck": neck,
        "head": neck + np.array([0.0, -p["snout_drop"], p["head_length"]]),
        "tail": np.array([0.0, y + p["tail_rise"], hz - p["tail_length"]]),
        "lthigh": np.array([-p["hip_width"], y, hz]),
        "lhknee": np.array([-p["hip_width"], y - p["knee_fraction"] * (y - p["paw_radius"]), hz]),
        "lhfoot": np.array([-p["hip_width"], p["paw_radius"], hz]),
        "lshoulder": np.array([-p["shoulder_width"], y, sz]),
        "lfknee": np.array([-p["shoulder_width"], y - p["knee_fraction"] * (y - p["paw_radius"]), sz]),
        "lffoot": np.array([-p["shoulder_width"], p["paw_radius"], sz]),
    }

    def T(v):
        return tuple(float(x) for x in v)

    parts = [
        Part("rump", T(j["hips"]), T(j["back"]), p["hip_radius"], p["body_radius"]),
        Part("chest", T(j["back"]), T(j["shoulders"]), p["body_radius"], p["chest_radius"]),
        Part("necks", T(j["shoulders"]), T(j["neck"]), p["neck_radius"], p["neck_radius"]),
        Part("skull", T(j["neck"]), T(j["neck"]), p["head_radius"], p["head_radius"]),
        Part("snout", T(j["neck"]), T(j["head"]), p["snout_radius"], p["snout_radius"]),
        Part("tailbone", T(j["hips"]), T(j["tail"]), p["tail_radius"], 0.5 * p["tail_radius"]),
        Part("lhthighbone", T(j["lthigh"]), T(j["lhknee"]), p["thigh_radius"], p["knee_radius"]),
        Part("lhshin", T(j["lhknee"]), T(j["lhfoot"]), p["knee_radius"], p["paw_radius"]),
        Part("lfupper", T(j["lshoulder"]), T(j["lfknee"]), p["thigh_radius"], p["knee_radius"]),
        Part("lfshin", T(j["lfknee"]), T(j["lffoot"]), p["knee_radius"], p["paw_radius"]),
    ]
    params = dict(p, seed=seed, variation=variation, segments=segments)
    return _character("quadruped", "quadruped", j, parts, segments, params)


# ------------------------------------------------------------------------------------------ fixtures
def _arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int64)


def make_sphere(radius: float = 1.0, subdivisions: int = 3, center=(0.0, 0.0, 0.0)):
    """An icosphere: (V, 3) float64, (F, 3) int64 (642 vertices at 3 subdivisions)."""
    V, F = _arrays(trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius))
    return V + np.asarray(center, dtype=np.float64), F


def make_box(extents=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)):
    """An axis-aligned box of 8 vertices and 12 triangles: (V, 3), (F, 3)."""
    V, F = _arrays(trimesh.creation.box(extents=extents))
    return V + np.asarray(center, dtype=np.float64), F


def make_capsule(length: float = 1.0, radius: float = 0.25, segments: int = 16):
    """A capsule along y, axis from (0, -length/2, 0) to (0, length/2, 0): (V, 3), (F, 3)."""
    a, b = (0.0, -0.5 * length, 0.0), (0.0, 0.5 * length, 0.0)
    solid = m3.Manifold.batch_hull([_sphere(a, radius, segments), _sphere(b, radius, segments)])
    mesh = solid.to_mesh64()
    V = np.array(mesh.vert_properties, dtype=np.float64)[:, :3]
    return V, np.array(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)


def make_open_sphere(radius: float = 1.0, subdivisions: int = 3, cap_height: float = 0.7):
    """An icosphere with the cap of faces whose centroid has y > ``cap_height * radius`` removed.

    Returns (V, 3), (F, 3) with the unused vertices dropped; the hole is one boundary loop.
    """
    V, F = make_sphere(radius, subdivisions)
    keep = V[F].mean(1)[:, 1] <= cap_height * radius
    F = F[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1, np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def make_two_spheres(radius: float = 1.0, distance: float = 3.0, subdivisions: int = 2):
    """Two disjoint icospheres (two components) centred at (±distance/2, 0, 0): (V, 3), (F, 3)."""
    Va, Fa = make_sphere(radius, subdivisions, (-0.5 * distance, 0.0, 0.0))
    Vb, Fb = make_sphere(radius, subdivisions, (0.5 * distance, 0.0, 0.0))
    return np.concatenate([Va, Vb]), np.concatenate([Fa, Fb + len(Va)])
