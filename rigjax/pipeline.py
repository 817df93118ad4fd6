"""The pipeline: mesh -> discretization -> discrete embedding -> refinement -> bone heat -> Rig.

The only module that knows the order of the stages. Each stage's time goes to stderr (when
``verbose``) and into ``Rig.report["timings"]``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._config import penalty_weights, read_toml
from .errors import EmbeddingError, RefinementError, RigError, SkinningError
from .mesh import Mesh, load_mesh
from .skeleton import Skeleton, load_skeleton, reduce_skeleton

_WEIGHT_SECTIONS = ("discrete", "refine")


@dataclass(frozen=True, eq=False)
class Rig:
    """A rigged character.

    Attributes
    ----------
    mesh : Mesh (normalized coordinates inside; ``mesh.to_input`` maps back).
    skeleton : Skeleton, the template that was embedded.
    joints : (J, 3) float64, joint positions in the input mesh's coordinates.
    weights : (V, J-1) float64, bone-heat weights per mesh vertex; column b is the bone from
        joint b+1 to its parent. Rows sum to 1.
    report : dict, JSON-serialisable: timings (s per stage and ``total``), counts, penalties,
        solver status, mesh diagnostics.
    """

    mesh: Mesh
    skeleton: Skeleton
    joints: np.ndarray
    weights: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def parents(self) -> np.ndarray:
        return np.asarray(self.skeleton.parents, dtype=np.int64)

    @property
    def names(self) -> tuple[str, ...]:
        return self.skeleton.names

    @property
    def joints_normalized(self) -> np.ndarray:
        return self.mesh.to_normalized(self.joints)

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) mesh vertices in input coordinates."""
        return self.mesh.input_vertices

    @property
    def input_weights(self) -> np.ndarray:
        """(V_used, J-1) weights in the input file's vertex order, for the input vertices that a
        face uses (the rows of Pinocchio's ``attachment.out``, which drops unreferenced ones)."""
        index = self.mesh.input_to_mesh
        return self.weights[index[index >= 0]]

    def deform(self, pose, *, root_translation=None, method: str = "lbs") -> np.ndarray:
        """Pose the mesh.

        ``pose``: per-joint local rotations about the rest joints, (..., J, 3) axis-angle,
        (..., J, 4) xyzw quaternions or (..., J, 3, 3) matrices; ``root_translation`` (..., 3)
        in input units; ``method`` ``"lbs"`` or ``"dqs"``. Returns (..., V, 3) input coordinates.
        """
        from . import deform

        if method not in ("lbs", "dqs"):
            raise RigError(f"unknown skinning method {method!r} (use 'lbs' or 'dqs')")
        transforms, _ = deform.pose_bones(pose, self.joints, self.skeleton.parents, root_translation)
        skin = deform.lbs if method == "lbs" else deform.dqs
        return np.asarray(skin(self.vertices, self.weights, transforms))

    def to_gltf(self, path: str | Path, motion=None) -> Path:
        """Write a skinned glTF 2.0 binary (``.glb``), optionally animated by a
        :class:`rigjax.motion.Motion` made for this rig (see :func:`motion_for_rig`)."""
        from .io import gltf

        path = Path(path)
        gltf.write_rig_glb(
            path, self.vertices, self.mesh.faces, self.joints, self.parents, self.names,
            self.weights, animation=motion,
        )
        return path

    def save(self, out_dir: str | Path) -> Path:
        """Write ``skeleton.out``, ``attachment.out``, ``rig.glb`` and ``report.json`` to ``out_dir``.

        Files are written to a temporary folder first and moved in at the end, so a failure
        never leaves partial output looking complete.
        """
        from .io import pinocchio

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".rigjax-", dir=out))
        try:
            pinocchio.write_skeleton_out(tmp / "skeleton.out", self.joints, self.parents)
            from_file = Path(self.mesh.source).is_file()
            # For a mesh from arrays the rows follow mesh.obj, written below.
            pinocchio.write_attachment_out(
                tmp / "attachment.out", self.input_weights if from_file else self.weights
            )
            self.to_gltf(tmp / "rig.glb")
            (tmp / "report.json").write_text(json.dumps(_jsonable(self.report), indent=2) + "\n")
            names = ["skeleton.out", "attachment.out", "rig.glb", "report.json"]
            if not from_file:  # a mesh from arrays: keep it with the rig
                self.mesh.to_trimesh(input_coordinates=True).export(tmp / "mesh.obj")
                names.append("mesh.obj")
            for name in names:
                os.replace(tmp / name, out / name)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return out


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, str | int | float | bool) or x is None:
        return x
    return str(x)


class _Stages:
    """Times the stages and reports them on stderr."""

    def __init__(self, verbose: bool):
        self.verbose = verbose
        self.timings: dict[str, float] = {}
        self.t0 = time.perf_counter()

    def run(self, name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        out = fn(*args, **kwargs)
        dt = time.perf_counter() - t
        self.timings[name] = self.timings.get(name, 0.0) + dt
        if self.verbose:
            print(f"[rigjax] {name:<12s} {dt:7.3f} s", file=sys.stderr, flush=True)
        return out

    def total(self) -> float:
        self.timings["total"] = time.perf_counter() - self.t0
        return self.timings["total"]


def load_options(config: str | Path | None) -> tuple[dict[str, list[float]], dict[str, Any]]:
    """Penalty weights and stage overrides from a user TOML (``rigjax rig --config``)."""
    weights = penalty_weights(config)
    overrides = {}
    if config is not None:
        data = read_toml(config)
        overrides = {k: v for k, v in data.items() if k not in _WEIGHT_SECTIONS and isinstance(v, dict)}
    return weights, overrides


def rig(
    mesh: str | Path | Mesh,
    skeleton: str | Path | Skeleton = "human",
    *,
    config: str | Path | None = None,
    joints: np.ndarray | None = None,
    hints: dict | None = None,
    beam_width: int | None = None,
    refine: bool = True,
    rotate=None,
    verbose: bool = False,
) -> Rig:
    """Rig a character.

    Parameters
    ----------
    mesh : a mesh file path or a :class:`Mesh`.
    skeleton : ``"human" | "quadruped" | "horse" | "centaur"``, a template TOML path, or a Skeleton.
    config : optional TOML with ``[discrete]`` / ``[refine]`` weights and stage overrides.
    joints : optional (J, 3) joint positions in input coordinates: skips embedding and
        refinement and skins with them (Pinocchio's ``-skel ... -nofit``).
    hints : optional ``{joint name: (x, y, z) | ((x, y, z), radius)}`` in input coordinates.
    beam_width : beam of the discrete search (``0`` = unbounded); default from the config.
    refine : run the continuous refinement (default True).
    rotate : optional rotation applied to the mesh before rigging, like Pinocchio's ``-rot``, for a
        character that does not stand y-up facing +z: a (3, 3) matrix R (rigs ``V @ R.T``) or
        ``(axis, degrees)`` with axis ``"x" | "y" | "z"`` or a 3-vector. The rig is given back in
        the mesh's own frame.
    verbose : print stage timings on stderr.
    """
    stages = _Stages(verbose)
    # The cheap inputs are checked before the mesh is read.
    weights, overrides = load_options(config)
    skel = load_skeleton(skeleton)
    m = mesh if isinstance(mesh, Mesh) else stages.run("load", load_mesh, mesh)
    report: dict[str, Any] = {
        "source": str(Path(m.source).resolve()) if Path(m.source).is_file() else m.source,
        "skeleton": skel.name,
        "skeleton_spec": skel.name if isinstance(skeleton, Skeleton) else str(skeleton),
        "mesh": dict(m.diagnostics),
        "weights": weights,
    }
    if joints is not None:
        J = np.asarray(joints, dtype=np.float64)
        if J.shape != (skel.n_joints, 3) or not np.all(np.isfinite(J)):
            raise RigError(
                f"given joints must be {skel.n_joints} finite 3D points for skeleton {skel.name!r}, "
                f"got shape {J.shape}"
            )
        joints_n = m.to_normalized(J)
        field_ = None
        work = m
    else:
        R = rotation_matrix(rotate)
        work = m
        if R is not None:
            from .mesh import mesh_from_arrays

            work = mesh_from_arrays(m.input_vertices @ R.T, m.faces, source=m.source)
            if work.n_vertices != m.n_vertices or len(work.faces) != len(m.faces):
                raise RigError(f"{m.source}: the rotated mesh does not keep its vertices")
            report["rotation"] = R
            if hints:
                hints = {k: _map_hint(v, lambda p: p @ R.T) for k, v in hints.items()}
        joints_n, field_ = _embed(work, skel, weights, overrides, hints, beam_width, refine, stages, report)
    from .skin import bone_heat

    w, skin_report = stages.run(
        "attach", bone_heat, work, joints_n, skel.parents, field=field_, params=overrides.get("skin")
    )
    w = np.asarray(w, dtype=np.float64)
    if not np.all(np.isfinite(w)) or (w < 0).any():
        raise SkinningError(f"{m.source}: bone heat produced invalid weights")
    report["skin"] = skin_report
    stages.total()
    report["timings"] = stages.timings
    joints_in = work.to_input(joints_n)
    if work is not m:
        joints_in = joints_in @ report["rotation"]  # back to the mesh's own frame
    return Rig(m, skel, joints_in, w, report)


def rotation_matrix(rotate) -> np.ndarray | None:
    """(3, 3) rotation from a matrix or ``(axis, degrees)``; None stays None."""
    if rotate is None:
        return None
    if isinstance(rotate, tuple | list) and len(rotate) == 2 and not np.ndim(rotate[1]):
        axis, deg = rotate
        if isinstance(axis, str):
            if axis.lower() not in ("x", "y", "z"):
                raise RigError(f"rotation axis must be x, y, z or a 3-vector, got {axis!r}")
            axis = np.eye(3)["xyz".index(axis.lower())]
        a = np.asarray(axis, dtype=np.float64)
        if a.shape != (3,) or not np.linalg.norm(a) > 0 or not np.isfinite(float(deg)):
            raise RigError(f"bad rotation {rotate!r}: need (axis, degrees)")
        from .deform import axis_angle_to_matrix

        return np.asarray(axis_angle_to_matrix(a / np.linalg.norm(a) * np.radians(float(deg))))
    R = np.asarray(rotate, dtype=np.float64)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise RigError("rotate must be a proper 3x3 rotation matrix or (axis, degrees)")
    return R


def _map_hint(v, point, scale: float = 1.0):
    """A hint ``(x, y, z)`` or ``((x, y, z), radius)`` with its point mapped by ``point`` and its
    radius multiplied by ``scale``."""
    if isinstance(v, tuple | list) and len(v) == 2 and np.ndim(v[0]) == 1:
        return (tuple(point(np.asarray(v[0], float))), float(v[1]) * scale)
    return tuple(point(np.asarray(v, float)))


def _embed(m, skel, weights, overrides, hints, beam_width, refine, stages, report):
    from .refine import refine_embedding
    from .search import discrete_embed
    from .spheres import discretize

    disc = stages.run("discretize", discretize, m, overrides or None)
    for k, v in disc.timings.items():
        stages.timings[f"discretize.{k}"] = v
    report["counts"] = dict(disc.counts)
    reduced = reduce_skeleton(skel)
    if hints:
        hints = {k: _map_hint(v, m.to_normalized, m.scale) for k, v in hints.items()}
    if disc.graph.n == 0:
        raise EmbeddingError(
            f"{m.source}: no interior spheres (the shape is thinner than the field tolerance everywhere)",
            joint=skel.names[0], best_penalty=0.0,
        )
    try:
        emb = stages.run(
            "discrete", discrete_embed, disc.graph, reduced, np.asarray(weights["discrete"]),
            beam_width=beam_width, hints=hints, params=overrides.get("embedding"),
        )
    except EmbeddingError as e:
        raise EmbeddingError(f"{m.source}: {e}", joint=e.joint, best_penalty=e.best_penalty) from None
    report["discrete"] = {
        "sites": emb.sites, "penalty": emb.penalty, "basis": emb.basis, **dict(emb.report)
    }
    joints_n = np.asarray(emb.joints)
    if refine:
        joints_n, rep = stages.run(
            "refine", refine_embedding, joints_n, skel, disc.field, disc.medial.centres,
            np.asarray(weights["refine"]), params=overrides.get("refine"),
        )
        joints_n = np.asarray(joints_n)
        if not np.all(np.isfinite(joints_n)):
            raise RefinementError(f"{m.source}: refinement produced non-finite joints")
        report["refine"] = rep
    return joints_n, disc.field




def load_rig(rig_dir: str | Path) -> Rig:
    """Read back a rig written by :meth:`Rig.save` (needs the mesh named in ``report.json``)."""
    from .io import pinocchio

    d = Path(rig_dir)
    rep_path = d / "report.json"
    if not rep_path.is_file():
        raise RigError(f"{d}: not a rig folder (no report.json)")
    try:
        report = json.loads(rep_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RigError(f"{rep_path}: unreadable ({e})") from None
    source = report.get("source")
    if not source or source.startswith("<"):
        mesh_path = d / "mesh.obj"
        if not mesh_path.is_file():
            raise RigError(f"{d}: the rig's mesh {source!r} is not a file and there is no mesh.obj")
        source = mesh_path
    m = load_mesh(source)
    skel = load_skeleton(report.get("skeleton_spec", report.get("skeleton", "human")))
    joints, parents = pinocchio.read_skeleton_out(d / "skeleton.out")
    if tuple(int(p) for p in parents) != tuple(skel.parents):
        raise RigError(f"{d / 'skeleton.out'}: joints do not match the skeleton {skel.name!r}")
    w_in = pinocchio.read_attachment_out(d / "attachment.out")
    index = m.input_to_mesh
    used = index[index >= 0]
    if len(w_in) != len(used) or w_in.shape[1] != skel.n_joints - 1:
        raise RigError(f"{d / 'attachment.out'}: {w_in.shape} weights do not fit the mesh {source}")
    w = np.zeros((m.n_vertices, skel.n_joints - 1))
    w[used] = w_in
    w /= np.maximum(w.sum(1, keepdims=True), 1e-12)
    return Rig(m, skel, joints, w, report)


def motion_for_rig(r: Rig, motion_path: str | Path, frames: int | None = None):
    """Read a motion (Pinocchio demo ``.txt`` or ``.bvh``) and retarget it onto ``r``."""
    from .motion import load_motion

    mo = load_motion(motion_path, rest_joints=r.joints, names=r.names, parents=r.skeleton.parents)
    if frames is not None:
        mo = mo.slice(0, frames)
    return mo


def save_animation(
    r: Rig, motion, out: str | Path, frames: int | None = None, step: int | None = None
) -> Path:
    """Animate ``r`` with ``motion`` (a path or a Motion): ``.glb`` (animated glTF) or ``.gif``."""
    out = Path(out)
    if out.suffix.lower() not in (".glb", ".gif"):
        raise RigError(f"{out}: the output must be a .glb or a .gif")
    mo = motion_for_rig(r, motion, frames) if isinstance(motion, str | Path) else motion
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".glb":
        return r.to_gltf(out, motion=mo)
    from . import preview

    if step is None:
        step = max(1, int(round(mo.fps / 15)))
    frames_rgb, fps = preview.render_motion(r.vertices, r.mesh.faces, r.weights, mo, step=step)
    return preview.save_gif(out, frames_rgb, fps)
