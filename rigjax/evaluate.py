"""Evaluating rigs against the rigged ground-truth corpus: loading ground truths, reading the
correspondence configs, rigging a split (``rigjax eval``) and the text table.

The metrics themselves are pure functions in :mod:`rigjax.metrics` (re-exported here, so
``rigjax.evaluate.cd_j2j`` works too).

Where the corpus is: the shared data root is an explicit argument or ``$RIGJAX_SHARED`` (the folder
holding ``corpus/rigged`` and ``reference``). Only the runner :func:`run_eval` (a development tool)
falls back to ``../shared`` next to the working directory, the layout of a development checkout.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from . import batch, pipeline
from ._config import packaged, read_toml, splits
from .correspondence import auto_correspondence, frame_rotation
from .errors import ConfigError, RigError
from .geometry import axis_vector, point_segment_distances, rotation_about_axis
from .metrics import (
    bone_carrier_distance,
    cd_b2b,
    cd_j2b,
    cd_j2j,
    filter_weights,
    mapped_joint_error,
    sample_bones,
    skin_metrics,
)
from .params import EvalParams, default_options, load_options

__all__ = [
    "GroundTruth", "shared_root", "rigged_corpus", "correspondence_config", "load_ground_truth",
    "sources_table", "load_auto_ground_truth", "read_rignet_skeleton", "modelsresource_cases",
    "load_modelsresource_case", "read_obj_vertices", "evaluate_rig", "end_errors", "END_JOINTS",
    "format_table", "split_models", "split_ground_truth", "run_eval",
    # re-exported from rigjax.metrics
    "sample_bones", "cd_j2j", "cd_j2b", "cd_b2b", "mapped_joint_error", "filter_weights",
    "bone_carrier_distance", "skin_metrics",
]

#: Environment variable naming the shared data root (``corpus/``, ``reference/``).
SHARED_ENV = "RIGJAX_SHARED"


def shared_root(shared: str | Path | None = None, *, dev_fallback: bool = False) -> Path:
    """The shared data root: ``shared`` if given, else ``$RIGJAX_SHARED``; else, only with
    ``dev_fallback`` (the runners), ``../shared`` of the working directory (a development
    checkout run from the repository root). ConfigError when none is set."""
    if shared is not None:
        return Path(shared)
    env = os.environ.get(SHARED_ENV)
    if env:
        return Path(env)
    if dev_fallback:
        return Path.cwd().parent / "shared"
    raise ConfigError(f"where is the shared data? pass its folder or set ${SHARED_ENV}")


def rigged_corpus(
    shared: str | Path | None = None, *, dev_fallback: bool = False, name: str = "rigged"
) -> Path:
    """A rigged ground-truth corpus ``<shared>/corpus/<name>`` (see :func:`shared_root`): ``rigged``
    (default), ``rigged_more`` (dev) or ``rigged_test`` (test)."""
    return shared_root(shared, dev_fallback=dev_fallback) / "corpus" / name


# --------------------------------------------------------------------------- ground truth


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """A ground-truth rig, restricted to the joints that are compared (``gt_select``).

    Attributes
    ----------
    model : str, corpus folder name. mesh_path : Path of ``<Name>.bind.obj`` (the rigger's input).
    vertices : (V, 3) float64, the bind.obj vertices (input units, file order).
    joints : (G, 3) float64 bind-pose joints, same frame. parents : (G,) int64, -1 for the root;
        a joint whose parent is not compared hangs from its nearest compared ancestor, and other
        roots (IK feet) from the nearest joint of the main tree (see ``attached_pieces``).
    names : G joint names. weighted : (G,) bool, carriers (joints with non-zero weights).
    weights : (V, G) float64 skin weights, rows sum to 1 (0 where a vertex has none).
    template : "human" | "quadruped" | None. correspondence : {template joint: gt name or None}.
    L : float, the mesh's longest bounding-box side (input units).
    all_names, all_joints : every joint of the skeleton file (for the correspondence).
    attached_pieces : [(root name, attached-to name)]. input_rotation : (3, 3) or None, the
        rotation that makes the model face the template's +z (from the correspondence config, or
        from the corpus's facing / up for the automatic ones).
    all_parents : (len(all_names),) int64 parents over ``all_names`` (-1 for roots).
    has_weights : False for a ground truth without skin weights (``weights`` is then (V, G) zeros and
        the skin metrics are skipped).
    """

    model: str
    mesh_path: Path
    vertices: np.ndarray
    joints: np.ndarray
    parents: np.ndarray
    names: tuple[str, ...]
    weighted: np.ndarray
    weights: np.ndarray
    template: str | None
    correspondence: dict[str, str | None]
    L: float
    all_names: tuple[str, ...] = ()
    all_joints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    attached_pieces: list[tuple[str, str]] = field(default_factory=list)
    input_rotation: np.ndarray | None = None
    all_parents: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    has_weights: bool = True


def read_obj_vertices(path: str | Path) -> np.ndarray:
    """The ``v`` lines of an OBJ file in file order, (V, 3) float64."""
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                rows.append(line.split()[1:4])
    if not rows:
        raise ConfigError(f"{path}: no vertices")
    return np.asarray(rows, dtype=np.float64)


def _correspondence_path(model: str) -> Path:
    return packaged("correspondence", model + ".toml")


def correspondence_config(model: str) -> dict[str, Any]:
    """The packaged ``configs/correspondence/<model>.toml`` as a dict."""
    return read_toml(_correspondence_path(model))


def _find_one(folder: Path, pattern: str) -> Path:
    hits = sorted(folder.glob(pattern))
    if len(hits) != 1:
        raise ConfigError(f"{folder}: expected one {pattern}, found {len(hits)}")
    return hits[0]


def load_ground_truth(
    model: str, corpus: str | Path | None = None, gt_select: str | None = None,
    params: EvalParams | None = None,
) -> GroundTruth:
    """Load a ground-truth model of the rigged corpus.

    Parameters
    ----------
    model : corpus folder name (``cesium_man``, ``fox``, ...). With a correspondence config its
        paths, template and joint map are used; without one (``spider``, ``rigged_simple``) the
        folder's single ``*.skeleton.json`` / ``*.bind.obj`` / ``*.weights.npz`` are read and
        ``template`` is None.
    corpus : the corpus folder (default :func:`rigged_corpus` named by the config's ``corpus`` key,
        ``rigged`` when it has none: ``$RIGJAX_SHARED/corpus/rigged``).
    gt_select : ``"weighted"`` (joints with skin weights), ``"weighted_or_rigid"`` (also joints
        carrying rigid parts) or ``"all"``; default from the config, else ``params.gt_select``.
    params : :class:`~rigjax.params.EvalParams`, default ``default_options().eval``.
    """
    cfg_path = _correspondence_path(model)
    cfg = read_toml(cfg_path) if cfg_path.exists() else {}
    root = Path(corpus) if corpus is not None else rigged_corpus(name=str(cfg.get("corpus", "rigged")))
    folder = root / model
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such ground-truth model folder")
    skel_path = root / cfg["gt_skeleton"] if "gt_skeleton" in cfg else _find_one(folder, "*.skeleton.json")
    mesh_path = root / cfg["gt_mesh"] if "gt_mesh" in cfg else _find_one(folder, "*.bind.obj")
    w_path = root / cfg["gt_weights"] if "gt_weights" in cfg else _find_one(folder, "*.weights.npz")
    p = default_options().eval if params is None else params
    select = gt_select or cfg.get("gt_select") or p.gt_select
    corr = {str(k): (None if v in ("", None) else str(v)) for k, v in cfg.get("joints", {}).items()}
    rot_cfg = cfg.get("input_rotation", {})
    rot = rot_cfg.get("matrix")
    if rot is None and "axis" in rot_cfg:
        try:
            axis, degrees = axis_vector(str(rot_cfg["axis"])), float(rot_cfg["degrees"])
            rot = rotation_about_axis(axis, np.radians(degrees))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{cfg_path}: [input_rotation] needs axis and degrees ({e})") from None
    return _rigged_ground_truth(model, skel_path, mesh_path, w_path, select, cfg.get("template"),
                                lambda names, parents, P: corr, rot)


def _rigged_ground_truth(model, skel_path, mesh_path, w_path, select, template, correspondence, rot):
    """The GroundTruth of the derived files of a rigged corpus model; ``correspondence(names, parents,
    positions)`` (every joint of the skeleton file) gives the joint map."""
    try:
        skel = json.loads(Path(skel_path).read_text())
        js = skel["skins"][0]["joints"]
        wz = np.load(w_path)
        W, wnames = np.asarray(wz["weights"], float), [str(n) for n in wz["joint_names"]]
    except (OSError, KeyError, ValueError) as e:
        raise ConfigError(f"{model}: cannot read the ground truth ({e})") from None
    names = [j["name"] for j in js]
    if wnames != names:
        raise ConfigError(f"{w_path}: joint columns do not match {skel_path}")
    V = read_obj_vertices(mesh_path)
    if len(V) != len(W):
        raise ConfigError(f"{w_path}: {len(W)} weight rows for {len(V)} vertices of {mesh_path}")
    P = np.array([j["bind_world"] for j in js], dtype=np.float64)
    par = np.array([names.index(j["parent"]) if j.get("parent") else -1 for j in js], dtype=np.int64)
    nonzero = W.max(axis=0) > 0
    has_w = np.array([bool(j.get("has_weights")) for j in js]) | nonzero
    rigid = np.array([bool(j.get("carries_rigid_parts")) for j in js])
    if select == "weighted":
        sel = has_w
    elif select == "weighted_or_rigid":
        sel = has_w | rigid
    elif select == "all":
        sel = np.ones(len(js), bool)
    else:
        raise ConfigError(f"{model}: unknown gt_select {select!r}")
    keep = np.flatnonzero(sel)
    pos = {int(i): k for k, i in enumerate(keep)}

    def compared_ancestor(i):
        p = par[i]
        while p >= 0 and not sel[p]:
            p = par[p]
        return p

    new_par = np.array([pos.get(int(compared_ancestor(i)), -1) for i in keep], dtype=np.int64)
    new_par, attached = _attach_pieces(P[keep], new_par)
    kn = [names[i] for i in keep]
    corr = correspondence(names, par, P)
    Ws = W[:, keep]
    s = Ws.sum(axis=1, keepdims=True)
    return GroundTruth(
        model=model,
        mesh_path=Path(mesh_path),
        vertices=V,
        joints=P[keep],
        parents=new_par,
        names=tuple(kn),
        weighted=Ws.max(axis=0) > 0,
        weights=Ws / np.where(s > 0, s, 1.0),
        template=template,
        correspondence=corr,
        L=float((V.max(0) - V.min(0)).max()),
        all_names=tuple(names),
        all_joints=P,
        attached_pieces=[(kn[r], kn[t]) for r, t in attached],
        input_rotation=None if rot is None else np.asarray(rot, dtype=np.float64),
        all_parents=par,
    )


# ------------------------------------------------ ground truths without a hand-written correspondence

#: Corpus class -> Pinocchio template (``SOURCES.md`` class column, ``cases.json`` class).
TEMPLATE_OF_CLASS = {"humanoid": "human", "biped": "human", "quadruped": "quadruped"}


def _axis_spec(text: str) -> str:
    t = text.strip().lower().replace(" ", "")
    if len(t) == 1:
        t = "+" + t
    if len(t) != 2 or t[0] not in "+-" or t[1] not in "xyz":
        raise ConfigError(f"not an axis: {text!r}")
    return t


def _rotation_or_none(up: str, facing: str) -> np.ndarray | None:
    R = frame_rotation(up, facing)
    return None if np.allclose(R, np.eye(3)) else R


def sources_table(corpus: str | Path) -> dict[str, dict[str, str]]:
    """The model table of a rigged corpus's ``SOURCES.md``: {folder: {"class", "up", "facing"}}.

    Reads the markdown table whose header has ``folder``, ``class`` and ``facing / up`` columns
    (``+X / +Y`` -> facing ``+x``, up ``+y``). ConfigError when there is none.
    """
    path = Path(corpus) / "SOURCES.md"
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e})") from None
    out: dict[str, dict[str, str]] = {}
    cols = None
    for line in lines:
        if not line.startswith("|"):
            cols = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cols is None:
            low = [c.lower() for c in cells]
            if "folder" in low and "class" in low and "facing / up" in low:
                cols = (low.index("folder"), low.index("class"), low.index("facing / up"))
            continue
        if set("".join(cells)) <= set("-: "):
            continue
        fo, cl, fu = (cells[i] for i in cols)
        facing, _, up = fu.partition("/")
        out[fo.strip("`* ")] = {"class": cl.lower(), "facing": _axis_spec(facing), "up": _axis_spec(up)}
    if not out:
        raise ConfigError(f"{path}: no model table with folder / class / facing / up columns")
    return out


def load_auto_ground_truth(
    model: str, corpus: str | Path, *, template: str | None = None, up: str | None = None,
    facing: str | None = None, gt_select: str | None = None, params: EvalParams | None = None,
) -> GroundTruth:
    """Load a rigged-corpus model that has no correspondence config (``rigged_test/``): the folder's
    ``*.skeleton.json`` / ``*.bind.obj`` / ``*.weights.npz``, the joint map from
    :func:`rigjax.correspondence.auto_correspondence` over every joint of the skeleton file.

    Parameters
    ----------
    model : folder name in ``corpus``. corpus : the corpus folder (holding ``SOURCES.md``).
    template, up, facing : default from the ``SOURCES.md`` table (class humanoid -> ``human``,
        quadruped -> ``quadruped``, other -> None; its ``facing / up`` column).
    gt_select, params : as :func:`load_ground_truth`. ``input_rotation`` is the rotation that makes
        the model face +z with +y up (None when it already does).
    """
    root = Path(corpus)
    folder = root / model
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such ground-truth model folder")
    if template is None or up is None or facing is None:
        row = sources_table(root).get(model)
        if row is None:
            raise ConfigError(f"{root / 'SOURCES.md'}: no row for {model}")
        template = TEMPLATE_OF_CLASS.get(row["class"]) if template is None else template
        up = row["up"] if up is None else up
        facing = row["facing"] if facing is None else facing
    p = default_options().eval if params is None else params
    tmpl = template

    def corr(names, parents, P):
        if tmpl is None:
            return {}
        return auto_correspondence(names, parents, P, tmpl, up=up, facing=facing)

    return _rigged_ground_truth(
        model, _find_one(folder, "*.skeleton.json"), _find_one(folder, "*.bind.obj"),
        _find_one(folder, "*.weights.npz"), gt_select or p.gt_select, tmpl, corr,
        _rotation_or_none(up, facing),
    )


def read_rignet_skeleton(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A RigNet ``rig_info`` skeleton (``joints NAME x y z`` / ``root NAME`` / ``hier PARENT CHILD``
    lines; ``skin`` lines ignored): (names, (J,) int64 parents, (J, 3) float64 positions), file order."""
    names: list[str] = []
    pos: list[list[float]] = []
    hier: list[tuple[str, str]] = []
    try:
        for line in Path(path).read_text().splitlines():
            f = line.split()
            if not f:
                continue
            if f[0] == "joints" and len(f) >= 5:
                names.append(f[1])
                pos.append([float(v) for v in f[2:5]])
            elif f[0] == "hier" and len(f) >= 3:
                hier.append((f[1], f[2]))
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: cannot read the skeleton ({e})") from None
    if not names:
        raise ConfigError(f"{path}: no joints lines")
    idx = {n: i for i, n in enumerate(names)}
    parents = np.full(len(names), -1, dtype=np.int64)
    for a, b in hier:
        if a not in idx or b not in idx:
            raise ConfigError(f"{path}: hier {a} {b} names an unknown joint")
        parents[idx[b]] = idx[a]
    return names, parents, np.asarray(pos, dtype=np.float64)


def modelsresource_cases(folder: str | Path) -> list[dict[str, Any]]:
    """The cases of ``<shared>/corpus/modelsresource/cases.json`` (a list of dicts)."""
    path = Path(folder) / "cases.json"
    try:
        return list(json.loads(path.read_text())["cases"])
    except (OSError, KeyError, ValueError) as e:
        raise ConfigError(f"{path}: cannot read the cases ({e})") from None


def load_modelsresource_case(case: str, folder: str | Path) -> GroundTruth:
    """A ModelsResource case (RigNet's quick start): mesh ``<id>_ori.obj``, the artist skeleton
    ``<id>_gt_skeleton.txt`` (every joint compared; no skin weights), template / facing / up from
    ``cases.json``, the joint map from :func:`rigjax.correspondence.auto_correspondence`.

    Parameters
    ----------
    case : the case id (``"1347"``). folder : the ``modelsresource`` corpus folder.
    """
    root = Path(folder)
    row = next((c for c in modelsresource_cases(root) if str(c.get("id")) == str(case)), None)
    if row is None:
        raise ConfigError(f"{root / 'cases.json'}: no case {case}")
    if not row.get("gt_skeleton"):
        raise ConfigError(f"modelsresource {case}: no ground-truth skeleton")
    template = row.get("template")
    template = template if template in ("human", "quadruped") else None
    up, facing = _axis_spec(row.get("up", "+y")), _axis_spec(row.get("faces_toward", "+z"))
    names, par, P = read_rignet_skeleton(root / row["gt_skeleton"])
    mesh_path = root / row["file"]
    V = read_obj_vertices(mesh_path)
    new_par, attached = _attach_pieces(P, par)
    corr = auto_correspondence(names, par, P, template, up=up, facing=facing) if template else {}
    return GroundTruth(
        model=str(case),
        mesh_path=mesh_path,
        vertices=V,
        joints=P,
        parents=new_par,
        names=tuple(names),
        weighted=np.zeros(len(names), dtype=bool),
        weights=np.zeros((len(V), len(names))),
        template=template,
        correspondence=corr,
        L=float((V.max(0) - V.min(0)).max()),
        all_names=tuple(names),
        all_joints=P,
        attached_pieces=[(names[r], names[t]) for r, t in attached],
        input_rotation=_rotation_or_none(up, facing),
        all_parents=par,
        has_weights=False,
    )


def _attach_pieces(joints: np.ndarray, parents: np.ndarray):
    """Hang every extra root from the nearest joint of the largest tree; returns (parents, [(r, t)])."""
    parents = parents.copy()
    roots = np.flatnonzero(parents < 0)
    if len(roots) <= 1:
        return parents, []

    def tree_of(r):
        members, frontier = [r], [r]
        while frontier:
            kids = np.flatnonzero(np.isin(parents, frontier))
            members.extend(kids.tolist())
            frontier = kids.tolist()
        return members

    trees = {int(r): tree_of(r) for r in roots}
    main = max(trees, key=lambda r: (len(trees[r]), -r))
    main_nodes = np.array(trees[main])
    attached = []
    for r in sorted(trees):
        if r == main:
            continue
        d = np.linalg.norm(joints[main_nodes] - joints[r], axis=1)
        t = int(main_nodes[np.argmin(d)])
        parents[r] = t
        attached.append((r, t))
    return parents, attached


# --------------------------------------------------------------------------- one rig, a table


def evaluate_rig(pred_joints, pred_parents, pred_names, pred_weights, gt: GroundTruth,
                 params: EvalParams | None = None) -> dict:
    """All metrics of one predicted rig against a ground truth.

    Parameters
    ----------
    pred_joints : (J, 3) joints in the ground truth's frame (input coordinates of ``gt.mesh_path``).
    pred_parents : (J,), pred_names : J template joint names.
    pred_weights : (V, J-1) weights per bind.obj vertex (Pinocchio's bone order), or None.
    gt : :class:`GroundTruth`. params : :class:`~rigjax.params.EvalParams` (default
        ``default_options().eval``).

    Returns
    -------
    dict: ``L``, ``cd_j2j``, ``cd_j2b``, ``cd_b2b`` (%), ``mapped`` (see :func:`mapped_joint_error`),
    ``skin`` (pred2gt) and ``skin_mutual`` (see :func:`skin_metrics`; None without predicted or
    ground-truth weights), and the counts ``n_pred_joints``, ``n_gt_joints``, ``n_pred_bones``,
    ``n_gt_bones``.
    """
    p = default_options().eval if params is None else params
    pj = np.asarray(pred_joints, dtype=np.float64)
    pp = np.asarray(pred_parents, dtype=np.int64)
    if pj.ndim != 2 or pj.shape[1] != 3 or len(pp) != len(pj) or not np.all(np.isfinite(pj)):
        raise RigError(f"predicted joints must be finite (J, 3) with J parents, got {pj.shape}")
    L = gt.L
    res: dict[str, Any] = {
        "L": L,
        "n_pred_joints": len(pj),
        "n_gt_joints": len(gt.joints),
        "n_pred_bones": int((pp >= 0).sum()),
        "n_gt_bones": int((gt.parents >= 0).sum()),
        "cd_j2j": cd_j2j(pj, gt.joints, L),
        "cd_j2b": cd_j2b(pj, pp, gt.joints, gt.parents, L),
        "cd_b2b": cd_b2b(pj, pp, gt.joints, gt.parents, L, step=p.b2b_step),
        "mapped": mapped_joint_error(pj, list(pred_names), gt.all_joints, gt.all_names,
                                     gt.correspondence, L),
        "skin": None,
        "skin_mutual": None,
    }
    if pred_weights is not None and gt.has_weights:
        kw = dict(gt_names=gt.names, vertices=gt.vertices, L=L, params=p)
        args = (pred_weights, pj, pp, gt.weights, gt.joints, gt.parents)
        res["skin"] = skin_metrics(*args, mode="pred2gt", **kw)
        res["skin_mutual"] = skin_metrics(*args, mode="mutual", **kw)
    return res


#: Template joints checked for "right" (a tuple is a preference order: first mapped one is used).
END_JOINTS = {
    "human": ["head", "lhand", "rhand", ("lfoot", "lankle"), ("rfoot", "rankle")],
    "quadruped": ["head", "lffoot", "rffoot", "lhfoot", "rhfoot"],
}


def _subtree_segments(gt, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) A, (K, 3) B: the mapped joint as a point, every bone of its subtree (all joints), and
    the segment from the joint to the centroid of the skin its subtree carries (dominant weight)."""
    names = list(gt.all_names)
    parents = [int(p) for p in gt.all_parents]
    i = names.index(name)
    members, frontier = {i}, [i]
    while frontier:
        kids = [k for k, p in enumerate(parents) if p in frontier]
        members.update(kids)
        frontier = kids
    P = gt.all_joints
    A = [P[i]]
    B = [P[i]]
    for k in members:
        if k != i and parents[k] in members:
            A.append(P[parents[k]])
            B.append(P[k])
    cols = [c for c, n in enumerate(gt.names) if names.index(n) in members]
    W = gt.weights
    if cols and len(W) and gt.has_weights:
        dom = np.argmax(W, axis=1)
        carried = np.isin(dom, cols) & (W.sum(axis=1) > 0)
        if carried.any():
            A.append(P[i])
            B.append(gt.vertices[carried].mean(axis=0))
    return np.array(A), np.array(B)


def end_errors(joints, names, gt: GroundTruth, template: str) -> dict[str, float]:
    """The end joints of a rig against the artist's (what "rigged right" judges).

    Parameters
    ----------
    joints : (J, 3) predicted joints in the ground truth's frame; names : their J template names.
    gt : the ground truth; template : ``"human"`` or ``"quadruped"`` (:data:`END_JOINTS`).

    Returns
    -------
    ``{template joint: % of L}``: the distance of each mapped end joint to the artist's joint, a bone of
    its subtree, or the segment from it to the centroid of the skin the subtree carries (the template's
    hand and foot are leaves at the extremity and its head a fat joint near the head's centre, where
    artists put wrist, ankle and skull base). A rig is right when every value is within tolerance
    (10 % in the benchmarks).
    """
    idx = {n: k for k, n in enumerate(names)}
    out = {}
    for spec in END_JOINTS[template]:
        cands = spec if isinstance(spec, tuple) else (spec,)
        t = next((c for c in cands if gt.correspondence.get(c)), None)
        if t is None:
            continue
        A, B = _subtree_segments(gt, gt.correspondence[t])
        d = point_segment_distances(np.asarray(joints[idx[t]])[None], A, B).min()
        out[t] = float(100.0 * d / gt.L)
    return out


def _fmt(x, spec="6.2f"):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-".rjust(int(spec.split(".")[0]))
    return format(x, spec)


def format_table(rows: list[dict]) -> str:
    """A plain-text table, one line per row.

    Each row is ``{"model": str, "status": "ok" | message, **evaluate_rig(...)}``; metrics a
    failed row lacks print as ``-`` and its status shows the failure.
    """
    w = max([20] + [len(str(r.get("model", "?"))) for r in rows])  # the longest name sets the column
    head = f"{'model':<{w}s} {'CD-J2J':>6s} {'J2B':>6s} {'B2B':>6s} {'mapped':>6s} " \
           f"{'skinP':>6s} {'skinR':>6s} {'L1':>6s}  status"
    lines = [head, "-" * len(head)]
    for r in rows:
        mapped = (r.get("mapped") or {}).get("mean")
        skin = r.get("skin") or {}
        lines.append(
            f"{str(r.get('model', '?')):<{w}s} {_fmt(r.get('cd_j2j'))} {_fmt(r.get('cd_j2b'))} "
            f"{_fmt(r.get('cd_b2b'))} {_fmt(mapped)} {_fmt(skin.get('precision'), '6.3f')} "
            f"{_fmt(skin.get('recall'), '6.3f')} {_fmt(skin.get('avg_l1'), '6.3f')}  {r.get('status', 'ok')}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- the models of a split


@cache
def _configs() -> dict[str, dict[str, Any]]:
    """{model: config} of every packaged ``configs/correspondence/*.toml``, sorted by model (read once
    per process: every model's lookup needs them all). Callers must not modify it."""
    return {p.stem: read_toml(p) for p in sorted(packaged("correspondence").glob("*.toml"))}


def _corpus_of(config: dict[str, Any]) -> str:
    return str(config.get("corpus", "rigged"))


def _auto_corpora(configs: dict[str, dict[str, Any]]) -> list[str]:
    """The corpora of every split that no correspondence config names: their ground truths get an
    automatic joint map (``cases.json`` cases or the ``SOURCES.md`` table)."""
    named = {_corpus_of(c) for c in configs.values()}
    return [c for s in splits().values() for c in s.get("corpora", []) if c not in named]


def split_models(
    split: str, shared: str | Path | None = None, *, rigged: bool = True, templated: bool = False
) -> list[str]:
    """The ground-truth models of a split (``configs/splits.toml``), named as
    :func:`split_ground_truth` loads them.

    Parameters
    ----------
    split : ``"dev"`` or ``"test"``. shared : the shared data root (see :func:`shared_root`); read
        only for a corpus without correspondence configs (``rigged_test``, ``modelsresource``).
    rigged : include the split's models of ``rigged/`` (``[split] rigged``). templated : of those, only
        the ones whose correspondence config names a template (else all; one without a config has none).

    Returns
    -------
    Model names, in this order: those with a correspondence config and a template (the ``rigged``
    ones and every one whose ``corpus`` is among the split's ``corpora``), sorted; the split's other
    ``rigged/`` models (``templated`` False; ``splits.toml`` order); then, for each of the split's
    corpora that no config names, its humanoids and quadrupeds (``SOURCES.md`` class; the folder
    name) or, for a corpus with a ``cases.json``, its cases with a template and a ground-truth
    skeleton (``<corpus>/<id>``).
    """
    all_splits = splits()
    if split not in all_splits:
        raise ConfigError(f"configs/splits.toml: no split {split!r}")
    sp = all_splits[split]
    configs = _configs()
    corpora = list(sp.get("corpora", []))
    mine = set(sp.get("rigged", [])) if rigged else set()
    out = [m for m, c in configs.items()
           if c.get("template") and (_corpus_of(c) in corpora or (_corpus_of(c) == "rigged" and m in mine))]
    if rigged and not templated:
        out += [m for m in sp.get("rigged", []) if m not in out]
    auto = [c for c in corpora if c in _auto_corpora(configs)]
    root = shared_root(shared) / "corpus" if auto else None
    for corpus in auto:
        folder = root / corpus
        if (folder / "cases.json").exists():
            out += [f"{corpus}/{c['id']}" for c in modelsresource_cases(folder)
                    if c.get("template") in END_JOINTS and c.get("gt_skeleton")]
        else:
            table = sources_table(folder)
            out += sorted(m for m, row in table.items() if TEMPLATE_OF_CLASS.get(row["class"]) in END_JOINTS)
    return out


def _locate(model: str, corpus_root: Path) -> tuple[str, Path, str]:
    """(kind, corpus folder, name) of a :func:`split_models` name: kind ``case`` (a ``cases.json``
    case), ``auto`` (a ``SOURCES.md`` model), ``config`` (a correspondence config) or ``plain`` (a
    ``rigged/`` folder without one)."""
    corpus, _, name = model.rpartition("/")
    if corpus:
        folder = corpus_root / corpus
        return ("case" if (folder / "cases.json").exists() else "auto"), folder, name
    configs = _configs()
    if model in configs:
        return "config", corpus_root / _corpus_of(configs[model]), model
    if (corpus_root / "rigged" / model).is_dir():
        return "plain", corpus_root / "rigged", model
    for corpus in _auto_corpora(configs):
        if (corpus_root / corpus / model).is_dir():
            return "auto", corpus_root / corpus, model
    raise ConfigError(f"{model}: no correspondence config and no such folder in {corpus_root}")


def split_ground_truth(
    model: str, shared: str | Path | None = None, *, params: EvalParams | None = None
) -> GroundTruth:
    """The ground truth of a :func:`split_models` name: :func:`load_ground_truth` for a model with a
    correspondence config or a ``rigged/`` folder, :func:`load_modelsresource_case` for
    ``<corpus>/<id>`` with a ``cases.json``, else :func:`load_auto_ground_truth` (a corpus no config
    names). shared : the shared data root (:func:`shared_root`); params : as :func:`load_ground_truth`."""
    kind, folder, name = _locate(model, shared_root(shared) / "corpus")
    if kind == "case":
        return load_modelsresource_case(name, folder)
    if kind == "auto":
        return load_auto_ground_truth(name, folder, params=params)
    return load_ground_truth(name, folder, params=params)


def _model_size(model: str, corpus_root: Path) -> int:
    """Bytes of a split model's mesh files (0 if none found): its rigging's cost, roughly."""
    try:
        kind, folder, name = _locate(model, corpus_root)
    except ConfigError:
        return 0
    paths = folder.glob(f"{name}_*.obj") if kind == "case" else (folder / name).glob("*.bind.obj")
    return sum(p.stat().st_size for p in paths)


def _row_summary(row: dict) -> dict:
    """The row, JSON-serialisable (non-finite floats as null)."""
    return pipeline._jsonable(row)


def _eval_model(task) -> dict[str, Any]:
    """One model of :func:`run_eval` (a top-level function: it runs in a worker too):
    ``(model, shared root, skeleton, config, eval params)`` -> its table row."""
    model, shared, skeleton, config, eval_params = task
    row: dict[str, Any] = {"model": model}
    try:
        gt = split_ground_truth(model, shared, params=eval_params)
        sk = skeleton or gt.template
        if sk is None:
            row["status"] = "skipped: no template (no correspondence config)"
            return row
        # Upright as the correspondence says: its rotation, or the frame as given (no automatic search).
        R = np.eye(3) if gt.input_rotation is None else gt.input_rotation
        r = pipeline.rig(gt.mesh_path, sk, config=config, rotate=R)
        weights = np.asarray(r.weights, dtype=np.float64)
        idx = np.asarray(r.mesh.input_to_mesh, dtype=np.int64)
        pw = np.where(idx[:, None] >= 0, weights[np.maximum(idx, 0)], 0.0)
        row.update(evaluate_rig(r.joints, r.parents, r.names, pw, gt, params=eval_params))
        row["status"] = "ok"
    except RigError as e:
        row["status"] = f"FAILED {type(e).__name__}: {e}"
    return row


def run_eval(
    split: str,
    skeleton=None,
    config: str | Path | None = None,
    out: str | Path | None = None,
    *,
    shared: str | Path | None = None,
    jobs: int | None = 1,
    scheduler=None,
) -> int:
    """Rig every ground-truth model of a split (:func:`split_models`: its ``rigged/`` models and
    every model of its corpora) and print the metric table on stdout (``rigjax eval``).

    Parameters
    ----------
    split : ``"dev"`` (the dev models of ``rigged/`` and the hand-mapped ``rigged_more/``) or
        ``"test"`` (the test models of ``rigged/``, the humanoids and quadrupeds of ``rigged_test/``
        and the ``modelsresource/`` cases, automatic joint maps). skeleton : template for every
        model (default: each model's correspondence template; a model with neither is skipped);
        each is rigged upright as its correspondence says (``input_rotation``, else as given).
        config : user TOML (weights and stage sections, :func:`rigjax.params.load_options`), passed
        to :func:`rigjax.pipeline.rig`; its ``[eval]`` section sets the metrics' parameters.
        out : optional path of the table of every row (:func:`rigjax.batch.write_table`):
        ``.parquet`` (needs pyarrow), ``.jsonl`` (JSON lines), any other name a JSON list.
        shared : the shared data root (default ``$RIGJAX_SHARED``, else ``../shared`` of the working
        directory: a development checkout).
        jobs, scheduler : where the models are rigged (:func:`rigjax.batch.run_tasks`, the biggest
        meshes first): default here, one after another; ``jobs=None`` one worker process per core;
        ``scheduler`` a Dask address or ``"local:N"``.

    Returns
    -------
    int: 0 when every model was rigged and evaluated, 1 when some row failed.
    """
    opts = load_options(config)  # validates the file before anything is rigged
    root = shared_root(shared, dev_fallback=True)
    models = split_models(split, root)
    tasks = [(model, root, skeleton, config, opts.eval) for model in models]
    rows: list[dict[str, Any]] = [{"model": m} for m in models]
    if out is not None and Path(out).suffix.lower() == ".parquet" and not batch.parquet_available():
        raise RigError(f"{out}: writing Parquet needs pyarrow: pip install 'rigjax[parquet]' "
                       "(or write .jsonl)")
    done = batch.run_tasks(
        _eval_model, tasks, jobs=jobs, scheduler=scheduler,
        on_error=lambda t, message: {"model": t[0], "status": f"FAILED {message}"},
        cost=lambda t: _model_size(t[0], t[1] / "corpus"),  # the biggest meshes first: workers end together
    )
    for i, row in tqdm(done, total=len(tasks), desc=f"eval {split}", unit="model", file=sys.stderr):
        rows[i] = row
    failed = any(str(r.get("status", "")).startswith("FAILED") for r in rows)
    print(format_table(rows))
    if out is not None:
        kind = Path(out).suffix.lower()
        batch.write_table([_row_summary(r) for r in rows], out,
                          kind=kind if kind in batch.TABLE_SUFFIXES else ".json")  # any other: JSON
    return 1 if failed else 0

