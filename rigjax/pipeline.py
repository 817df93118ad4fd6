"""The pipeline: mesh -> discretization -> discrete embedding -> refinement -> bone heat -> Rig.

The only module that knows the order of the stages. Each stage's time goes to stderr (when
``verbose``) and into ``Rig.report["timings"]``.
"""

from __future__ import annotations

import dataclasses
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

from . import deform, preview
from ._cache import stage_done
from ._x64 import float64
from .errors import EmbeddingError, RefinementError, RigError, SkinningError
from .geometry import map_hints, rotation_about_axis
from .io import gltf, pinocchio
from .mesh import Mesh, load_mesh, mesh_from_arrays, write_obj
from .motion import load_motion
from .orient import (
    MirrorPlane,
    frame_check,
    frame_rotation,
    mirror_angle,
    mirror_plane,
    orient,
    screen,
    snap_to_axis,
)
from .params import EmbeddingParams, Options, load_options
from .placement import load_placement, load_rest, place_inside
from .refine import refine_embedding
from .search import discrete_embed
from .skeleton import Skeleton, load_skeleton, reduce_skeleton
from .skin import bone_heat
from .spheres import discretize
from .template_select import rank_templates, relevant_below, template_fit
from .verdict import rig_signals, verdict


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
    options : the :class:`~rigjax.params.Options` the rig was made with.
    """

    mesh: Mesh
    skeleton: Skeleton
    joints: np.ndarray
    weights: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)
    options: Options | None = None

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
        if method not in ("lbs", "dqs"):
            raise RigError(f"unknown skinning method {method!r} (use 'lbs' or 'dqs')")
        J = self.skeleton.n_joints
        try:
            P = np.asarray(pose, dtype=np.float64)
        except (TypeError, ValueError):
            raise RigError(
                f"pose must be an array of per-joint rotations, got {type(pose).__name__}"
            ) from None
        ok = (P.ndim >= 2 and P.shape[-2:] == (J, 3)) or (P.ndim >= 2 and P.shape[-2:] == (J, 4)) or (
            P.ndim >= 3 and P.shape[-3:] == (J, 3, 3)
        )
        if not ok:
            raise RigError(
                f"pose must be (..., {J}, 3) axis-angle, (..., {J}, 4) quaternions or (..., {J}, 3, 3) "
                f"matrices for skeleton {self.skeleton.name!r}, got shape {P.shape}"
            )
        if not np.all(np.isfinite(P)):
            raise RigError("pose has non-finite values")
        if root_translation is not None:
            T = np.asarray(root_translation, dtype=np.float64)
            if T.shape[-1:] != (3,) or not np.all(np.isfinite(T)):
                raise RigError(f"root_translation must be (..., 3) finite, got shape {T.shape}")
        return _deform(self, P, root_translation, method)

    def view(self, **options):
        """An interactive 3D plotly figure of the rig (:func:`rigjax.view.view_rig`; ``rigjax[view]``)."""
        from .view import view_rig  # plotly is an optional dependency: imported on use

        return view_rig(self, **options)

    def to_gltf(self, path: str | Path, motion=None) -> Path:
        """Write a skinned glTF 2.0 binary (``.glb``), optionally animated by a
        :class:`rigjax.motion.Motion` made for this rig (see :func:`motion_for_rig`).

        Joint nodes are named with the side as Blender expects (:func:`rigjax.io.gltf.side_names`:
        template ``lhand`` at -x is ``hand.R``). A mesh with an appearance (texture coordinates,
        normals, materials: :class:`rigjax.mesh.Appearance`) is written as the input's own
        vertices and triangles, with its UVs, materials and images; the weights of a welded vertex
        go to each of its copies.
        """
        path = Path(path)
        opts = self.options or load_options()
        m = self.mesh
        names = gltf.side_names(self.names, self.skeleton.positions)
        a, arrays = m.appearance, m.input_arrays
        if a is None or arrays is None:
            gltf.write_rig_glb(
                path, self.vertices, m.faces, self.joints, self.parents, names,
                self.weights, animation=motion, params=opts.gltf,
            )
            return path
        if a.normal is not None:
            normals = a.normal
        else:  # the welded mesh's normals: no shading crease along a UV seam
            normals = m.to_input_order(gltf.vertex_normals(self.vertices, m.faces), fill="nearest")[a.vertex]
        gltf.write_rig_glb(
            path, arrays[0][a.vertex], a.faces, self.joints, self.parents, names,
            m.to_input_order(self.weights, fill="nearest")[a.vertex], animation=motion, normals=normals,
            uv=a.uv, face_material=a.material, materials=a, params=opts.gltf,
        )
        return path

    def save(self, out_dir: str | Path) -> Path:
        """Write ``skeleton.out``, ``attachment.out``, ``rig.glb``, ``mesh.obj``, ``preview.png`` and
        ``report.json`` to ``out_dir``: a folder that stands alone (:func:`load_rig` and ``rigjax
        animate`` need nothing else; ``report["source"]`` only says where the mesh came from).

        ``mesh.obj`` is the input mesh exactly (every vertex in the input's order, 17 digits, with
        its texture coordinates and normals per corner), so the rows of ``attachment.out`` (the
        input vertices a face uses, as Pinocchio writes them) line up with it.

        Files are written to a hidden temporary folder beside ``out_dir`` first. A new (or empty)
        ``out_dir`` is then put in place by one rename; into an existing folder the files are
        moved one by one with ``report.json`` last, so a folder with ``report.json`` is complete.
        Other files in ``out_dir`` are left alone. Leftover temporary folders of a killed run are
        removed by the next save to the same place.
        """
        out = Path(out_dir)
        if out.exists() and not out.is_dir():
            raise RigError(f"{out}: the output exists and is not a folder")
        parent = out.resolve().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RigError(f"{out}: cannot create the output folder ({e.strerror})") from None
        prefix = f".rigjax-tmp-{out.resolve().name}-"
        for stale in parent.glob(prefix + "*"):
            shutil.rmtree(stale, ignore_errors=True)
        try:
            tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
            os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700; the rig folder gets the usual mode
        except OSError as e:
            raise RigError(f"{out}: cannot write the output folder ({e.strerror})") from None
        try:
            names = self._write_files(tmp)
            if not out.exists() or (out.is_dir() and not any(out.iterdir())):
                if out.exists():
                    out.rmdir()
                os.replace(tmp, out)
            else:
                for name in names:  # report.json last: its presence marks a complete rig
                    os.replace(tmp / name, out / name)
        except OSError as e:
            raise RigError(f"{out}: cannot write the rig ({e.strerror or e})") from None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return out

    def _write_files(self, folder: Path) -> list[str]:
        pinocchio.write_skeleton_out(folder / "skeleton.out", self.joints, self.parents)
        # The rows follow the input's vertex order when the input arrays are known (mesh.obj is
        # then the input), else the kept vertices' (mesh.obj is then those).
        rows = self.input_weights if self.mesh.input_arrays is not None else self.weights
        pinocchio.write_attachment_out(folder / "attachment.out", rows)
        self.to_gltf(folder / "rig.glb")
        write_obj(folder / "mesh.obj", self.mesh)
        opts = self.options or load_options()
        preview.rig_preview(
            folder / "preview.png", self.vertices, self.mesh.faces, self.joints, self.parents, self.weights,
            rotation=np.asarray(self.report.get("rotation", np.eye(3)), dtype=np.float64),
            params=opts.preview,
        )
        (folder / "report.json").write_text(json.dumps(_jsonable(self.report), indent=2) + "\n")
        return ["skeleton.out", "attachment.out", "rig.glb", "mesh.obj", "preview.png", "report.json"]


@float64
def _deform(r: Rig, pose, root_translation, method):
    transforms, _ = deform.pose_bones(pose, r.joints, r.skeleton.parents, root_translation)
    skin = deform.lbs if method == "lbs" else deform.dqs
    return np.asarray(skin(r.vertices, r.weights, transforms))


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
        stage_done(name)  # gives memory back when the application asked for it (the CLI does)
        return out

    def total(self) -> float:
        self.timings["total"] = time.perf_counter() - self.t0
        return self.timings["total"]


def resolve_options(config: str | Path | Options | None) -> Options:
    """``None`` (the packaged defaults), a user TOML path, or an :class:`Options` as it is."""
    if isinstance(config, Options):
        return config
    if config is None or isinstance(config, str | os.PathLike):
        return load_options(config)
    raise RigError(f"config must be a TOML path or a rigjax.Options, got {type(config).__name__}")


def as_mesh(mesh, params=None) -> Mesh:
    """A :class:`Mesh` from a path, a Mesh, a ``(vertices (V, 3), faces (F, 3))`` pair or a
    ``trimesh.Trimesh``; anything else is a :class:`RigError` saying what is expected."""
    if isinstance(mesh, Mesh):
        return mesh
    if isinstance(mesh, str | os.PathLike):
        return load_mesh(mesh, params=params)
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces") and not isinstance(mesh, np.ndarray):
        return mesh_from_arrays(
            np.asarray(mesh.vertices), np.asarray(mesh.faces), source=f"<{type(mesh).__name__}>",
            params=params,
        )
    if isinstance(mesh, tuple | list) and len(mesh) == 2:
        return mesh_from_arrays(mesh[0], mesh[1], params=params)
    raise RigError(
        "mesh must be a file path, a rigjax.Mesh, a (vertices, faces) pair or a trimesh.Trimesh, "
        f"got {type(mesh).__name__}"
    )


#: Beam widths above this would allocate beyond any machine (the configuration's own bound).
_MAX_BEAM = next(f for f in dataclasses.fields(EmbeddingParams) if f.name == "beam_width").metadata["le"]


def _check_beam_width(beam_width):
    if beam_width is None:
        return None
    if isinstance(beam_width, bool) or not isinstance(beam_width, int | np.integer) or beam_width < 0:
        raise RigError(f"beam_width must be an integer >= 0 (0 = exact search), got {beam_width!r}")
    if beam_width > _MAX_BEAM:
        raise RigError(f"beam_width must be at most {_MAX_BEAM}, got {beam_width}")
    return int(beam_width)


def _check_hints(hints) -> dict | None:
    """``{name: (x, y, z) | ((x, y, z), radius)}`` with finite numbers, as floats."""
    if hints is None:
        return None
    if not isinstance(hints, Mapping):
        raise RigError(f"hints must be a dict {{joint name: (x, y, z)}}, got {type(hints).__name__}")
    out = {}
    for name, v in hints.items():
        try:
            if isinstance(v, tuple | list) and len(v) == 2 and np.ndim(v[0]) == 1:
                pt, rad = np.asarray(v[0], dtype=np.float64), float(v[1])
                good = pt.shape == (3,) and np.all(np.isfinite(pt)) and np.isfinite(rad) and rad > 0
                value = (tuple(pt), rad)
            else:
                pt = np.asarray(v, dtype=np.float64)
                good = pt.shape == (3,) and np.all(np.isfinite(pt))
                value = tuple(pt)
        except (TypeError, ValueError):
            good = False
        if not good:
            raise RigError(f"hint for {name!r} must be (x, y, z) or ((x, y, z), radius > 0), got {v!r}")
        out[str(name)] = value
    return out


@float64
def rig(
    mesh,
    skeleton: str | Path | Skeleton = "auto",
    *,
    config: str | Path | Options | None = None,
    joints: np.ndarray | None = None,
    hints: dict | None = None,
    beam_width: int | None = None,
    refine: bool = True,
    rotate=None,
    up: str | None = None,
    forward: str | None = None,
    verbose: bool = False,
) -> Rig:
    """Rig a character.

    Parameters
    ----------
    mesh : a mesh file path, a :class:`Mesh`, a ``(vertices, faces)`` pair or a ``trimesh.Trimesh``.
    skeleton : ``"auto"`` (default: the best of ``[template] candidates``, compared fairly),
        ``"human" | "quadruped" | "horse" | "centaur"``, a template TOML path, or a Skeleton.
    config : a TOML path with ``[discrete]`` / ``[refine]`` weights and stage overrides, or an
        :class:`~rigjax.params.Options` (e.g. ``rigjax.default_options()`` with a section replaced).
    joints : optional (J, 3) joint positions in input coordinates: skips embedding and
        refinement and skins with them (Pinocchio's ``-skel ... -nofit``).
    hints : optional ``{joint name: (x, y, z) | ((x, y, z), radius)}`` in input coordinates.
    beam_width : beam of the discrete search (``0`` = exact within a budget, the default).
    refine : run the continuous refinement (default True).
    rotate : a rotation applied to the mesh before rigging: a (3, 3) matrix R (rigs ``V @ R.T``),
        ``(axis, degrees)`` with axis ``"x" | "y" | "z"`` or a 3-vector, or a list of these applied
        in order. ``up`` / ``forward`` (``"+z"``, ``"-x"``, ...) name the character's frame instead
        (applied before ``rotate``). With none of the three the frame is found automatically
        (``report["orientation"]``). The rig is given back in the mesh's own frame.
    verbose : print stage timings (and a doubtful verdict) on stderr.

    Every rig carries ``report["verdict"] = {"status": "ok" | "doubtful", "reasons": [...]}``.
    """
    stages = _Stages(verbose)
    # The cheap inputs are checked before the mesh is read.
    opts = resolve_options(config)
    beam_width = _check_beam_width(beam_width)
    hints = _check_hints(hints)
    R_user = _frame(rotate, up, forward)
    auto_template = isinstance(skeleton, str) and skeleton == "auto"
    if auto_template:
        templates = [load_skeleton(t, params=opts.skeleton) for t in opts.template.candidates]
    else:
        templates = [load_skeleton(skeleton, params=opts.skeleton)]
    if hints and auto_template:  # only the templates that have every hinted joint
        templates = [t for t in templates if all(n in t.names for n in hints)] or templates
    for name in hints or {}:
        if not any(name in t.names for t in templates):
            known = ", ".join(templates[0].names)
            raise RigError(f"hint for unknown joint {name!r} (joints of {templates[0].name}: {known})")
    if mesh is None:
        raise RigError("mesh is None: give a file path, a rigjax.Mesh or (vertices, faces)")
    m = stages.run("load", as_mesh, mesh, opts.normalize) if not isinstance(mesh, Mesh) else mesh
    report: dict[str, Any] = {
        "source": str(Path(m.source).resolve()) if Path(m.source).is_file() else m.source,
        "skeleton": None,
        "skeleton_spec": skeleton.name if isinstance(skeleton, Skeleton) else str(skeleton),
        "mesh": dict(m.diagnostics),
        "weights": {"discrete": list(opts.weights.discrete), "refine": list(opts.weights.refine)},
        "config": opts.source,
    }
    if joints is not None:
        skel = _template_for_joints(templates, joints, auto_template)
        report["skeleton"] = skel.name
        J = np.asarray(joints, dtype=np.float64)
        joints_n = m.to_normalized(J)
        field_ = None
        work = m
        skin_joints = joints_n
        report["verdict"] = {"status": "ok", "reasons": [], "note": "joints given: nothing was searched"}
    else:
        skel, R, work, disc, choice = _choose_frame_and_template(
            m, templates, auto_template, R_user, opts, hints, stages, report
        )
        report["skeleton"] = skel.name
        if R is not None:
            if work is None:  # the mesh moved: discretize it again in its new frame
                work = mesh_from_arrays(
                    m.input_vertices @ R.T, m.faces, source=m.source, params=opts.normalize
                )
            if work.n_vertices != m.n_vertices or len(work.faces) != len(m.faces):
                raise RigError(f"{m.source}: the rotated mesh does not keep its vertices")
            report["rotation"] = R
            if hints:
                hints = map_hints(hints, lambda p: p @ R.T)
        joints_n, field_, emb, disc = _embed(
            work, skel, opts, hints, beam_width, refine, stages, report, disc
        )
        skin_joints = joints_n
        if refine:  # the learned pivots; bone heat keeps the refined bones, whose regions it was made for
            joints_n, report["placement"] = _place(joints_n, skel, disc.field, work, opts.placement)
        report["verdict"] = stages.run(
            "verdict", _verdict, work, skel, disc, emb, choice, opts, hints
        )
    w, skin_report = stages.run(
        "attach", bone_heat, work, skin_joints, skel.parents, field=field_,
        params=opts.skin if stages.verbose else dataclasses.replace(opts.skin, progress_vertices=0)
    )
    w = np.asarray(w, dtype=np.float64)
    if not np.all(np.isfinite(w)) or (w < 0).any():
        raise SkinningError(f"{m.source}: bone heat produced invalid weights")
    report["skin"] = skin_report
    stages.total()
    report["timings"] = stages.timings
    def to_input(J):
        J = work.to_input(J)
        return J @ report["rotation"] if work is not m else J  # back to the mesh's own frame

    joints_in = to_input(joints_n)
    if report.get("placement", {}).get("applied"):
        report["placement"]["refined_joints"] = to_input(skin_joints).tolist()  # before the placement
    if verbose and report["verdict"]["status"] != "ok":
        reasons = "; ".join(report["verdict"]["reasons"])
        print(f"[rigjax] doubtful rig: {reasons}", file=sys.stderr, flush=True)
    return Rig(m, skel, joints_in, w, report, opts)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _frame(rotate, up, forward) -> np.ndarray | None:
    """The user's frame: ``frame_rotation(up, forward)`` then ``rotate``; None when none is given."""
    R = rotation_matrix(rotate)
    if up is None and forward is None:
        return R
    try:
        F = frame_rotation(up or "+y", forward or "+z")
    except ValueError as e:
        raise RigError(str(e)) from None
    return F if R is None else R @ F


def _template_for_joints(templates: list[Skeleton], joints, auto: bool) -> Skeleton:
    try:
        J = np.asarray(joints, dtype=np.float64)
    except (TypeError, ValueError):
        J = np.zeros(0)
    fits = [t for t in templates if J.shape == (t.n_joints, 3)]
    if not fits or not np.all(np.isfinite(J)):
        want = " or ".join(f"{t.n_joints} finite 3D points for skeleton {t.name!r}" for t in templates)
        raise RigError(f"given joints must be {want}, got shape {J.shape}")
    if auto and len(fits) > 1:
        raise RigError(
            f"{len(J)} joints fit several templates ({', '.join(t.name for t in fits)}): pass the skeleton"
        )
    return fits[0]


def _family(name: str) -> str:
    return "human" if name == "human" else "four-legged"


def _penalties(found: dict) -> dict[str, float]:
    """{template: its screening penalty (inf when nothing fitted)}."""
    return {k: (np.inf if v is None else float(v.penalty)) for k, v in found.items()}


def _choose_frame_and_template(m, templates, auto_template, R_user, opts, hints, stages, report,
                               mirror: MirrorPlane | None = None, snap: bool = True):
    """Find the frame (unless given) and the template (if ``auto``) on one discretization of the
    mesh as given (or as snapped by its mirror plane). Returns (skeleton, R or None, the rotated
    mesh and its discretization when they can be reused (else None, None), choice info for the
    verdict). ``mirror``: the mesh's plane if already found; ``snap`` False: not snapped by it."""
    choice: dict[str, Any] = {"auto_template": auto_template}
    if not auto_template and R_user is not None:
        report["orientation"] = {"source": "given", "R": R_user}
        return templates[0], R_user, None, None, choice
    base, R_pre, snap_deg = m, R_user, 0.0
    if mirror is None and R_user is None and opts.orient.mirror_max_residual > 0:
        mirror = stages.run("mirror", mirror_plane, m.vertices, m.faces, params=opts.orient)
    m_plane = mirror  # in m's frame
    if mirror is not None and snap:
        S, deg = snap_to_axis(mirror.normal)
        if mirror.residual <= opts.orient.mirror_max_residual and deg >= opts.orient.mirror_min_snap_degrees:
            # The mesh is turned by the snap and discretized there (not the graph turned): the
            # axis frames of a snapped mesh then see the octree of the mesh given upright.
            R_pre, snap_deg = S, deg
    if R_pre is not None:
        base = mesh_from_arrays(m.input_vertices @ R_pre.T, m.faces, source=m.source, params=opts.normalize)
        if mirror is not None:
            mirror = _turned_plane(mirror, m, base, R_pre)
    disc = _discretize(base, opts, stages)
    _check_graph(disc, base, templates[0])
    Rh = np.eye(3) if R_pre is None else R_pre
    hints_n = (
        map_hints(hints, lambda p: base.to_normalized(p @ Rh.T), base.scale)
        if hints else None
    )
    weights = np.asarray(opts.weights.discrete)
    found: dict[str, Any] = {}
    searched_below: dict[str, float] = {}
    names = {t.name for t in templates}
    variants = {k: v for k, v in opts.template.variants.items()
                if auto_template and v in names and k in names}
    for t in [t for t in templates if t.name not in variants] + [t for t in templates if t.name in variants]:
        spans, lifts = _fits(found, base.vertices, templates, disc.graph.radii)
        if t.name in variants:
            ranked = rank_templates(_penalties(found), opts.template, spans, lifts)
            if not np.isfinite(ranked[0]["penalty"]) or ranked[0]["template"] != variants[t.name]:
                continue
        red = reduce_skeleton(t)
        # Frames of a later template that cannot come near the best so far change no choice and no
        # verdict: they are not searched (the template's ranking row then says "searched_below").
        beat = relevant_below(_penalties(found), opts.template, opts.verdict, lifts)
        try:
            if R_user is None:
                found[t.name] = stages.run(
                    "orient", orient, disc.graph, red, base.vertices, weights, hints=hints_n,
                    params=opts.orient, embed_params=opts.embedding, beat=beat,
                    mirror=mirror if snap else None,
                )
            else:
                found[t.name] = stages.run(
                    "screen", screen, disc.graph, red, weights, hints=hints_n, params=opts.orient,
                    embed_params=opts.embedding,
                )
        except EmbeddingError:
            found[t.name] = None
        if np.isfinite(beat) and R_user is None:
            searched_below[t.name] = float(beat)
    pens = _penalties(found)
    if not any(np.isfinite(list(pens.values()))):
        # The screening beam found nothing anywhere: the frame as given, with the full search (its
        # exact branch and bound finds embeddings a width-16 beam misses on many-part characters).
        for t in templates:
            try:
                emb = discrete_embed(
                    disc.graph, reduce_skeleton(t), weights, hints=hints_n, params=opts.embedding
                )
            except EmbeddingError:
                continue
            if R_user is None:  # no frame was compared: the verdict says the frame is unsure
                choice["front_score"], choice["axis_gap"] = 0.0, 0.0
            report["orientation"] = {
                "source": "given" if R_user is not None else "as given (no frame fitted)",
                "R": R_pre if R_pre is not None else np.eye(3),
            }
            if auto_template:
                report["templates"] = [{"template": t.name, "penalty": float(emb.penalty), "score": None}]
            return t, R_pre, base, disc, choice
        names = ", ".join(pens)
        raise EmbeddingError(
            f"{m.source}: no template fits ({names}; every axis frame tried)" if R_user is None
            else f"{m.source}: no template fits ({names})",
            joint=templates[0].names[0], best_penalty=0.0,
        )
    ranking = rank_templates(pens, opts.template, *_fits(found, base.vertices, templates, disc.graph.radii))
    skel = next(t for t in templates if t.name == ranking[0]["template"])
    if auto_template:
        for r in ranking:
            if r["template"] in searched_below:
                r["searched_below"] = searched_below[r["template"]]
        report["templates"] = ranking
        other = [r for r in ranking if _family(r["template"]) != _family(skel.name)]
        if other:
            choice["template_gap"] = float(other[0]["score"] - ranking[0]["score"])
    if R_user is not None:
        report["orientation"] = {"source": "given", "R": R_user}
        return skel, R_user, base, disc, choice
    res = found[skel.name]
    if snap_deg and not res.mirror_used:
        # A frame off the plane fitted far better (orient's mirror_overrule): the snap came from a
        # wrong plane, so the search is made again on the mesh as given.
        return _choose_frame_and_template(m, templates, auto_template, R_user, opts, hints, stages,
                                          report, mirror=m_plane, snap=False)
    choice["front_score"] = float(res.front_score)
    choice["axis_gap"] = float(res.axis_runner_up_penalty - res.penalty)
    if res.mirror_used:
        choice["mirror_angle"] = mirror_angle(res.R, mirror.normal)
    S = np.eye(3) if R_pre is None else R_pre  # the frames below are of the snapped mesh
    report["orientation"] = {
        "source": "auto", "R": res.R @ S, "penalty": res.penalty, "runner_up": res.runner_up @ S,
        "runner_up_penalty": res.runner_up_penalty, "front_score": res.front_score,
        "axis_runner_up": None if res.axis_runner_up is None else res.axis_runner_up @ S,
        "axis_runner_up_penalty": res.axis_runner_up_penalty,
        "votes": res.votes, "seconds": res.seconds,
        "mirror": None if mirror is None else {
            "normal": S.T @ mirror.normal, "residual": mirror.residual,
            "used": res.mirror_used,
            "overruled": mirror.residual <= opts.orient.mirror_max_residual and not res.mirror_used,
            "snap_degrees": snap_deg or res.snap_degrees, "yaws_tried": res.yaws_tried},
    }
    if np.allclose(res.R, np.eye(3), atol=1e-12):
        return skel, R_pre, base, disc, choice
    return skel, res.R @ S, None, None, choice


def _turned_plane(mp: MirrorPlane, m: Mesh, base: Mesh, R) -> MirrorPlane:
    """The mirror plane ``mp`` of ``m``'s normalized frame in that of ``base`` (``m`` turned by R
    and normalized again)."""
    n = R @ mp.normal
    q = base.to_normalized(m.to_input(mp.offset * mp.normal[None]) @ R.T)[0]
    return MirrorPlane(normal=n, offset=float(q @ n), residual=mp.residual)


def _fits(found: dict, vertices, templates, radii) -> tuple[dict, dict]:
    """({template: span}, {template: foot lift}) of the templates embedded so far, each in its
    own frame (:func:`rigjax.template_select.template_fit`); ``radii`` (n,) of the graph searched."""
    skel = {t.name: t for t in templates}
    spans, lifts = {}, {}
    for name, res in found.items():
        if res is not None:
            spans[name], lifts[name] = template_fit(res, reduce_skeleton(skel[name]), vertices, radii)
    return spans, lifts


def _discretize(m: Mesh, opts: Options, stages) -> Any:
    disc = stages.run("discretize", discretize, m, field=opts.field, medial=opts.medial, spheres=opts.spheres)
    for k, v in disc.timings.items():
        stages.timings[f"discretize.{k}"] = stages.timings.get(f"discretize.{k}", 0.0) + v
    return disc


def _check_graph(disc, m: Mesh, skel: Skeleton) -> None:
    if disc.graph.n == 0:
        raise EmbeddingError(
            f"{m.source}: no interior spheres (the shape is thinner than the field tolerance everywhere)",
            joint=skel.names[0], best_penalty=0.0,
        )


def _verdict(work: Mesh, skel: Skeleton, disc, emb, choice: dict, opts: Options, hints) -> dict:
    """``{"status", "reasons", "signals"}`` of the discrete embedding in the rigging frame."""
    reduced = reduce_skeleton(skel)
    if "front_score" not in choice:  # a frame the user gave: check it the same way
        hints_n = (
            map_hints(hints, work.to_normalized, work.scale) or None
        )
        mirror = (mirror_plane(work.vertices, work.faces, params=opts.orient)
                  if opts.orient.mirror_max_residual > 0 else None)
        fc = frame_check(
            disc.graph, reduced, work.vertices, np.asarray(opts.weights.discrete), embedding=emb,
            hints=hints_n, params=opts.orient, embed_params=opts.embedding, mirror=mirror,
        )
        choice = {**choice, "front_score": fc["front_score"], "axis_gap": fc["axis_gap"],
                  "mirror_angle": fc["mirror_angle"]}
    signals = rig_signals(
        skel.names, skel.parents, np.asarray(emb.joints), work.vertices, symmetric=skel.symmetric,
        signed_distance=disc.field.value, penalty=emb.penalty, basis=emb.basis,
        exact=emb.report.get("optimal") is True, front_score=choice.get("front_score"),
        axis_gap=choice.get("axis_gap"), template_gap=choice.get("template_gap"),
        typical_penalty=opts.template.typical_penalty.get(skel.name),
        template=skel.name if choice.get("auto_template") else None,
        mirror_angle=choice.get("mirror_angle"),
    )
    out = verdict(signals, opts.verdict)
    out["signals"] = signals
    return out


def _one_rotation(spec) -> np.ndarray:
    if isinstance(spec, tuple | list) and len(spec) == 2 and not np.ndim(spec[1]):
        axis, deg = spec
        if isinstance(axis, str):
            if axis.lower() not in ("x", "y", "z"):
                raise RigError(f"rotation axis must be x, y, z or a 3-vector, got {axis!r}")
            axis = np.eye(3)["xyz".index(axis.lower())]
        try:
            a = np.asarray(axis, dtype=np.float64)
            deg = float(deg)
        except (TypeError, ValueError):
            raise RigError(f"bad rotation {spec!r}: need (axis, degrees)") from None
        if a.shape != (3,) or not np.linalg.norm(a) > 0 or not np.all(np.isfinite(a)) or not np.isfinite(deg):
            raise RigError(f"bad rotation {spec!r}: need (axis, degrees)")
        return rotation_about_axis(a, np.radians(deg))
    try:
        R = np.asarray(spec, dtype=np.float64)
    except (TypeError, ValueError):
        R = np.zeros(0)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or (
        np.linalg.det(R) < 0
    ):
        raise RigError("rotate must be a proper 3x3 rotation matrix, (axis, degrees) or a list of these")
    return R


def rotation_matrix(rotate) -> np.ndarray | None:
    """(3, 3) rotation from a matrix, ``(axis, degrees)`` or a list of these (applied in order:
    the first one first); None stays None."""
    if rotate is None:
        return None
    if isinstance(rotate, list) and rotate and not (len(rotate) == 2 and not np.ndim(rotate[1])) and (
        np.ndim(rotate) != 2
    ):
        R = np.eye(3)
        for spec in rotate:
            R = _one_rotation(spec) @ R
        return R
    return _one_rotation(rotate)


def _embed(m: Mesh, skel: Skeleton, opts: Options, hints, beam_width, refine, stages, report, disc=None):
    """Discrete embedding (exact by default) and refinement in ``m``'s frame; ``disc`` reuses a
    discretization of ``m``. Returns (joints (J, 3) normalized, field, embedding, discretization)."""
    if disc is None:
        disc = _discretize(m, opts, stages)
    report["counts"] = dict(disc.counts)
    reduced = reduce_skeleton(skel)
    if hints:
        hints = map_hints(hints, m.to_normalized, m.scale)
    _check_graph(disc, m, skel)
    try:
        emb = stages.run(
            "discrete", discrete_embed, disc.graph, reduced, np.asarray(opts.weights.discrete),
            beam_width=beam_width, hints=hints, params=opts.embedding,
        )
    except EmbeddingError as e:
        raise EmbeddingError(f"{m.source}: {e}", joint=e.joint, best_penalty=e.best_penalty) from None
    report["discrete"] = {
        "sites": emb.sites, "penalty": emb.penalty, "basis": emb.basis, **dict(emb.report)
    }
    if emb.report.get("optimal") is False and stages.verbose:
        print(
            f"[rigjax] the discrete search ran out of its budget: best found {emb.penalty:.4g}, "
            f"lower bound {emb.report.get('lower_bound', float('nan')):.4g} (not proved optimal)",
            file=sys.stderr, flush=True,
        )
    joints_n = np.asarray(emb.joints)
    if refine:
        joints_n, rep = stages.run(
            "refine", refine_embedding, joints_n, _rest_skeleton(skel, opts.placement), disc.field,
            disc.medial.centres, np.asarray(opts.weights.refine), params=opts.refine,
        )
        joints_n = np.asarray(joints_n)
        if not np.all(np.isfinite(joints_n)):
            raise RefinementError(f"{m.source}: refinement produced non-finite joints")
        report["refine"] = rep
    return joints_n, disc.field, emb, disc


def _rest_skeleton(skel: Skeleton, params) -> Skeleton:
    """The template the refinement sees: with its learned rest pose (``[placement] rest_pose``, the
    table's ``[rest]``), else itself. The discrete search always uses the template as given."""
    D = load_rest(skel, params.tables.get(skel.name)) if params.rest_pose else None
    return skel if D is None else dataclasses.replace(skel, positions=np.asarray(skel.positions) + D)


def _place(joints_n: np.ndarray, skel: Skeleton, field, m: Mesh, params) -> tuple[np.ndarray, dict]:
    """The learned placement of refined joints (normalized, ``m``'s frame = the template's), kept
    inside the volume (:func:`rigjax.placement.place_inside`). The report holds each joint's depth
    in input units (what learning needs).

    Only the joints move: bone heat still runs on the refined bones. The placement moves the leaf
    joints most (the head to the skull base, a foot to the ankle), and bone heat weighs each vertex by
    its distance to the bones: a bone ending at the ankle would no longer reach the toes.
    """
    C = load_placement(skel, params.tables.get(skel.name)) if params.enabled else None
    if C is None:
        depth = np.maximum(-np.asarray(field.value(joints_n)), 0.0)
        return joints_n, {"enabled": params.enabled, "applied": False, "depth": (depth / m.scale).tolist()}
    placed, rep = place_inside(joints_n, skel, C, field.value, params.inside_steps, params.leaves)
    moved = rep["moved"] / m.scale
    return placed, {"enabled": True, "applied": True, "depth": (rep["depth"] / m.scale).tolist(),
                    "moved_max": float(moved.max()), "moved_mean": float(moved.mean()),
                    "pulled_inside": rep["pulled_inside"]}


@float64
def load_rig(rig_dir: str | Path, config: str | Path | Options | None = None) -> Rig:
    """Read back a rig written by :meth:`Rig.save`: its ``mesh.obj`` (with the look, whose
    materials and images come from ``rig.glb``), ``skeleton.out``, ``attachment.out`` and
    ``report.json``. A folder from before ``mesh.obj`` was always written falls back to the mesh
    named in ``report.json``."""
    opts = resolve_options(config)
    d = Path(rig_dir)
    rep_path = d / "report.json"
    if not rep_path.is_file():
        raise RigError(f"{d}: not a rig folder (no report.json)")
    try:
        report = json.loads(rep_path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RigError(f"{rep_path}: unreadable ({e})") from None
    if not isinstance(report, dict):
        raise RigError(f"{rep_path}: not a rigjax report")
    mesh_path = d / "mesh.obj"
    if not mesh_path.is_file():
        source = report.get("source")
        if not isinstance(source, str) or not source or source.startswith("<") or not Path(source).is_file():
            raise RigError(f"{d}: no mesh.obj in the rig folder and its source mesh {source!r} is not a file")
        mesh_path = Path(source)
    m = load_mesh(mesh_path, params=opts.normalize)
    if m.appearance is not None and mesh_path.parent == d and (d / "rig.glb").is_file():
        try:
            m = dataclasses.replace(m, appearance=gltf.with_rig_materials(m.appearance, d / "rig.glb"))
        except gltf.GltfError:  # the look is best effort: the rig works without its materials
            pass
    spec = report.get("skeleton_spec")
    if not isinstance(spec, str) or spec == "auto":  # the template that "auto" chose
        spec = report.get("skeleton") or "human"
    skel = load_skeleton(spec, params=opts.skeleton)
    joints, parents = pinocchio.read_skeleton_out(d / "skeleton.out")
    if tuple(int(p) for p in parents) != tuple(skel.parents):
        raise RigError(f"{d / 'skeleton.out'}: joints do not match the skeleton {skel.name!r}")
    w_in = pinocchio.read_attachment_out(d / "attachment.out")
    index = m.input_to_mesh
    used = index[index >= 0]
    if len(w_in) != len(used) or w_in.shape[1] != skel.n_joints - 1:
        raise RigError(f"{d / 'attachment.out'}: {w_in.shape} weights do not fit the mesh {mesh_path}")
    w = np.zeros((m.n_vertices, skel.n_joints - 1))
    w[used] = w_in
    w /= np.maximum(w.sum(1, keepdims=True), 1e-12)
    return Rig(m, skel, joints, w, report, opts)


def motion_for_rig(r: Rig, motion_path: str | Path, frames: int | None = None):
    """Read a motion (Pinocchio demo ``.txt`` or ``.bvh``) and retarget it onto ``r``."""
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, int) or frames < 1):
        raise RigError(f"frames must be a positive integer, got {frames!r}")
    opts = r.options or load_options()
    mo = load_motion(
        motion_path, rest_joints=r.joints, names=r.names, parents=r.skeleton.parents, params=opts.motion
    )
    if frames is not None:
        mo = mo.slice(0, frames)
    return mo


@float64
def save_animation(
    r: Rig, motion, out: str | Path, frames: int | None = None, step: int | None = None
) -> Path:
    """Animate ``r`` with ``motion`` (a path or a Motion): ``.glb`` (animated glTF) or ``.gif``."""
    out = Path(out)
    if out.suffix.lower() not in (".glb", ".gif"):
        raise RigError(f"{out}: the output must be a .glb or a .gif")
    mo = motion_for_rig(r, motion, frames) if isinstance(motion, str | Path) else motion
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RigError(f"{out}: cannot create the folder ({e.strerror})") from None
    if out.suffix.lower() == ".glb":
        return r.to_gltf(out, motion=mo)
    if step is None:
        step = max(1, int(round(mo.fps / 15)))
    opts = r.options or load_options()
    frames_rgb, fps = preview.render_motion(
        r.vertices, r.mesh.faces, r.weights, mo, step=step, params=opts.preview
    )
    return preview.save_gif(out, frames_rgb, fps)
