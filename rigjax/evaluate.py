"""Evaluation of a rig against a ground truth: RigNet's skeleton metrics and skinning metrics.

Skeleton metrics (RigNet, Xu et al. 2020), all in **percent of the mesh's longest bounding-box
side** ``L`` (input units):

* ``cd_j2j`` — symmetric Chamfer distance between the two joint sets (mean of the two one-sided
  mean nearest-neighbour distances);
* ``cd_j2b`` — joints of each skeleton against the bone *segments* of the other (exact
  point-to-segment distances), symmetric;
* ``cd_b2b`` — bones against bones: both skeletons' bones sampled every ``b2b_step * L``
  (endpoints included, as RigNet's ``sample_bone``), symmetric Chamfer of the samples;
* ``mapped_joint_error`` — per template joint, the distance to its ground-truth joint named by
  ``configs/correspondence/<model>.toml``.

Skinning metrics (precision / recall of the influencing bones per vertex, micro-averaged over
all vertices, and the mean per-vertex L1 distance of the weight vectors). Predicted bones follow
Pinocchio's convention (bone ``b`` = joint ``b+1`` -> its parent, weight column ``b``); a
ground-truth *carrier* is a joint with skin weights. Each predicted bone is mapped to its nearest
carrier (``pred2gt``); in ``mutual`` mode each carrier is also mapped to its nearest predicted
bone and the connected groups of that bipartite mapping are compared. Predicted weights are
summed into the mapped carriers (or groups), then weights below ``min_weight`` or below
``rel_weight`` times the row's maximum are dropped and rows renormalised; ground-truth weights are
used as they are (every non-zero weight is an influence).

Bone-to-carrier distance: the mean of the two one-sided mean distances between the predicted
bone segment and the carrier's geometry, which is the union of the segments from the carrier to
each of its children; a leaf carrier's segment runs from the joint to the weighted centroid of
its vertices (to the joint itself when no vertices are given).
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._config import CONFIG_DIR, read_toml, splits, stage_params
from .errors import ConfigError, RigError

#: Where the per-model correspondence configs live.
CORRESPONDENCE_DIR = CONFIG_DIR / "correspondence"

_EVAL_DEFAULTS = {
    "min_weight": 1e-3,
    "rel_weight": 0.35,
    "b2b_step": 0.0025,
    "map_samples": 101,
    "gt_select": "weighted",
}


def eval_params(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``[eval]`` parameters of ``configs/stages.toml`` (with built-in defaults), updated."""
    p = dict(_EVAL_DEFAULTS)
    p.update(stage_params("eval"))
    if overrides:
        p.update(overrides)
    return p


# --------------------------------------------------------------------------- geometry helpers


def _bones(joints: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) parent ends and (K, 3) child ends of every joint that has a parent."""
    parents = np.asarray(parents, dtype=np.int64)
    child = np.flatnonzero(parents >= 0)
    return joints[parents[child]], joints[child]


def point_segment_distance(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distances (N, K) from points ``P`` (N, 3) to the segments ``A[k]``-``B[k]`` (K, 3)."""
    P = np.asarray(P, dtype=np.float64)
    D = B - A
    l2 = np.einsum("kd,kd->k", D, D)
    V = P[:, None, :] - A[None, :, :]
    t = np.einsum("nkd,kd->nk", V, D) / np.where(l2 > 0, l2, 1.0)[None]
    t = np.clip(np.where(l2[None] > 0, t, 0.0), 0.0, 1.0)
    Q = A[None] + t[..., None] * D[None]
    return np.linalg.norm(P[:, None, :] - Q, axis=2)


def _chamfer(X: np.ndarray, Y: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean of the two one-sided mean nearest-neighbour distances."""
    from scipy.spatial import cKDTree

    return 0.5 * (cKDTree(Y).query(X)[0].mean() + cKDTree(X).query(Y)[0].mean())


def sample_bones(joints: np.ndarray, parents: np.ndarray, step: float) -> np.ndarray:
    """Points along every bone, ``round(length / step)`` intervals, both ends included; (N, 3).

    A skeleton without bones gives its joints.
    """
    A, B = _bones(np.asarray(joints, dtype=np.float64), parents)
    if len(A) == 0:
        return np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    out = []
    for a, b in zip(A, B):
        k = int(np.round(np.linalg.norm(b - a) / step))
        t = np.arange(k + 1) / max(k, 1)
        out.append(a + t[:, None] * (b - a))
    return np.concatenate(out)


# --------------------------------------------------------------------------- skeleton metrics


def cd_j2j(pred_joints, gt_joints, L: float) -> float:
    """CD-J2J: symmetric Chamfer distance of the joint sets (J, 3), (G, 3), in % of ``L``."""
    return 100.0 * _chamfer(np.asarray(pred_joints, float), np.asarray(gt_joints, float)) / L


def cd_j2b(pred_joints, pred_parents, gt_joints, gt_parents, L: float) -> float:
    """CD-J2B: each skeleton's joints against the other's bone segments, symmetric, in % of ``L``.

    A skeleton without bones stands in with its joints (as points).
    """
    P = np.asarray(pred_joints, float)
    G = np.asarray(gt_joints, float)
    pa, pb = _bones(P, pred_parents)
    ga, gb = _bones(G, gt_parents)
    if len(pa) == 0:
        pa = pb = P
    if len(ga) == 0:
        ga = gb = G
    d1 = point_segment_distance(P, ga, gb).min(1).mean()
    d2 = point_segment_distance(G, pa, pb).min(1).mean()
    return 100.0 * 0.5 * (d1 + d2) / L


def cd_b2b(pred_joints, pred_parents, gt_joints, gt_parents, L: float, step: float | None = None) -> float:
    """CD-B2B: bones sampled every ``step * L`` (``step`` from ``[eval] b2b_step``), symmetric
    Chamfer of the samples, in % of ``L``."""
    step = eval_params()["b2b_step"] if step is None else step
    X = sample_bones(pred_joints, pred_parents, step * L)
    Y = sample_bones(gt_joints, gt_parents, step * L)
    return 100.0 * _chamfer(X, Y) / L


def mapped_joint_error(pred_joints, pred_names, gt_joints, gt_names, correspondence, L: float) -> dict:
    """Distance of each template joint to its named ground-truth joint, in % of ``L``.

    Parameters
    ----------
    pred_joints : (J, 3) predicted joints; pred_names : J template joint names.
    gt_joints : (G, 3) ground-truth joints; gt_names : G names.
    correspondence : ``{template joint: gt joint name or None}``.

    Returns
    -------
    dict: ``mean``, ``max``, ``argmax`` (template name), ``n``, ``per_joint`` {name: %},
    ``unresolved`` (template joints of the correspondence without a usable pair).
    """
    pj = np.asarray(pred_joints, float)
    gj = np.asarray(gt_joints, float)
    pidx = {n: i for i, n in enumerate(pred_names)}
    gidx = {n: i for i, n in enumerate(gt_names)}
    per, unresolved = {}, []
    for t, g in correspondence.items():
        if g is None or t not in pidx or g not in gidx:
            unresolved.append(t)
            continue
        per[t] = float(100.0 * np.linalg.norm(pj[pidx[t]] - gj[gidx[g]]) / L)
    if not per:
        return {"mean": float("nan"), "max": float("nan"), "argmax": None, "n": 0,
                "per_joint": {}, "unresolved": unresolved}
    arg = max(per, key=per.get)
    return {"mean": float(np.mean(list(per.values()))), "max": per[arg], "argmax": arg, "n": len(per),
            "per_joint": per, "unresolved": unresolved}


# --------------------------------------------------------------------------- skinning metrics


def filter_weights(W: np.ndarray, min_weight: float, rel_weight: float) -> np.ndarray:
    """Drop weights below ``min_weight`` or below ``rel_weight`` x the row's maximum; renormalise
    the rows (rows left empty stay zero). (V, K) -> (V, K)."""
    W = np.asarray(W, dtype=np.float64)
    keep = (W >= min_weight) & (W >= rel_weight * W.max(axis=1, keepdims=True)) & (W > 0)
    out = np.where(keep, W, 0.0)
    s = out.sum(axis=1, keepdims=True)
    return out / np.where(s > 0, s, 1.0)


def _carrier_segments(gt_joints, gt_parents, carriers, gt_weights, vertices):
    """(K, 3), (K, 3) segment ends and (K,) owning carrier of each carrier's geometry."""
    G = np.asarray(gt_joints, float)
    par = np.asarray(gt_parents, dtype=np.int64)
    A, B, owner = [], [], []
    for c in carriers:
        kids = np.flatnonzero(par == c)
        if len(kids):
            for k in kids:
                A.append(G[c])
                B.append(G[k])
                owner.append(c)
        else:
            tail = G[c]
            if vertices is not None:
                w = gt_weights[:, c]
                tail = (w[:, None] * vertices).sum(0) / w.sum()
            A.append(G[c])
            B.append(tail)
            owner.append(c)
    return np.array(A), np.array(B), np.array(owner, dtype=np.int64)


def bone_carrier_distance(pred_joints, pred_parents, gt_joints, gt_parents, gt_weights,
                          vertices=None, n_samples: int | None = None) -> np.ndarray:
    """Distance (B, G) of each predicted bone to each ground-truth carrier, input units; ``inf``
    for joints without weights.

    Bone ``b`` is the segment from joint ``b+1`` to its parent. The distance is the mean of the
    two one-sided mean distances between ``n_samples`` points of the bone and the carrier's
    segments (see the module docstring), each segment sampled with ``n_samples`` points.
    """
    n = int(eval_params()["map_samples"] if n_samples is None else n_samples)
    P = np.asarray(pred_joints, float)
    par = np.asarray(pred_parents, dtype=np.int64)
    if len(P) < 2 or par[0] >= 0 or (par[1:] < 0).any():
        raise RigError("skin metrics need a predicted tree rooted at joint 0 (Pinocchio's bone order)")
    pa, pe = P[par[1:]], P[1:]
    W = np.asarray(gt_weights, float)
    carriers = np.flatnonzero(W.max(axis=0) > 0)
    ga, gb, owner = _carrier_segments(gt_joints, gt_parents, carriers, W, vertices)
    t = np.linspace(0.0, 1.0, n)
    nb, ns = len(pa), len(ga)
    S = (pa[:, None] + t[None, :, None] * (pe - pa)[:, None]).reshape(-1, 3)     # (nb*n, 3)
    T = (ga[:, None] + t[None, :, None] * (gb - ga)[:, None]).reshape(-1, 3)     # (ns*n, 3)
    d_sg = point_segment_distance(S, ga, gb).reshape(nb, n, ns)                  # pred samples -> segs
    d_gs = point_segment_distance(T, pa, pe).reshape(ns, n, nb).mean(1)          # seg samples -> bones
    D = np.full((nb, W.shape[1]), np.inf)
    for c in carriers:
        own = owner == c
        d1 = d_sg[:, :, own].min(axis=2).mean(axis=1)
        d2 = d_gs[own].mean(axis=0)
        D[:, c] = 0.5 * (d1 + d2)
    return D


def _groups(p2g: dict[int, int], g2p: dict[int, int], n_bones: int) -> list[tuple[list[int], list[int]]]:
    """Connected components of the bipartite mapping: [(pred bones, gt carriers)]."""
    parent: dict[tuple[str, int], tuple[str, int]] = {}

    def find(x):
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    def union(x, y):
        parent[find(x)] = find(y)

    for b, c in p2g.items():
        union(("p", b), ("g", c))
    for c, b in g2p.items():
        union(("g", c), ("p", b))
    comps: dict[tuple[str, int], tuple[list[int], list[int]]] = {}
    for b in range(n_bones):
        comps.setdefault(find(("p", b)), ([], []))[0].append(b)
    for c in sorted(set(p2g.values()) | set(g2p)):
        comps.setdefault(find(("g", c)), ([], []))[1].append(c)
    return sorted(comps.values(), key=lambda g: (min(g[1]) if g[1] else 10**9, g[0]))


def _prf(P: np.ndarray, G: np.ndarray) -> tuple[float, float, float]:
    tp = np.logical_and(P > 0, G > 0).sum()
    npred, ngt = (P > 0).sum(), (G > 0).sum()
    prec = float(tp / npred) if npred else float("nan")
    rec = float(tp / ngt) if ngt else float("nan")
    return prec, rec, float(np.abs(P - G).sum(axis=1).mean())


def skin_metrics(pred_weights, pred_joints, pred_parents, gt_weights, gt_joints, gt_parents, *,
                 gt_names=None, vertices=None, mode: str = "pred2gt", L: float | None = None,
                 pred_to_gt=None, gt_to_pred=None, filter_gt: bool = False,
                 params: dict | None = None) -> dict:
    """Skinning precision, recall and average L1 of predicted against ground-truth weights.

    Parameters
    ----------
    pred_weights : (V, J-1) predicted weights, column b = bone from joint b+1 to its parent.
    pred_joints : (J, 3), pred_parents : (J,) with joint 0 the root.
    gt_weights : (V, G) ground-truth weights (rows with no weight are left out of the metrics).
    gt_joints : (G, 3), gt_parents : (G,) (-1 for a root), same vertex order and frame.
    gt_names : optional G names (for the report; default the indices as strings).
    vertices : optional (V, 3) mesh vertices: leaf carriers then reach to their weighted centroid.
    mode : ``"pred2gt"`` (each bone to its nearest carrier) or ``"mutual"`` (and each carrier to
        its nearest bone; connected groups are compared).
    L : scale for the reported distances (``pred_to_gt_dist`` in % of ``L``; default 1 = units).
    pred_to_gt, gt_to_pred : optional fixed mappings ``{bone: gt index or name}`` /
        ``{gt index or name: bone}`` replacing the nearest-bone rule.
    filter_gt : also filter the ground-truth weights like the predicted ones.
    params : overrides of ``[eval]`` (``min_weight``, ``rel_weight``, ``map_samples``).

    Returns
    -------
    dict: ``precision``, ``recall``, ``avg_l1``, ``mode``, ``n_valid_vertices``, ``n_gt_carriers``,
    ``n_pred_bones``, ``pred_to_gt`` {bone: name}, ``pred_to_gt_dist`` {bone: % of L},
    ``gt_carriers_unreached`` (pred2gt) or ``groups`` [{pred_bones, gt}] (mutual).
    """
    if mode not in ("pred2gt", "mutual"):
        raise ValueError(f"mode must be 'pred2gt' or 'mutual', got {mode!r}")
    p = eval_params(params)
    PW = np.asarray(pred_weights, float)
    GW = np.asarray(gt_weights, float)
    nb = len(pred_joints) - 1
    if PW.ndim != 2 or PW.shape[1] != nb:
        raise RigError(f"predicted weights must be (V, {nb}) for {nb + 1} joints, got {PW.shape}")
    if GW.ndim != 2 or GW.shape[0] != PW.shape[0] or GW.shape[1] != len(gt_joints):
        raise RigError(f"ground-truth weights {GW.shape} do not fit {PW.shape[0]} vertices and "
                       f"{len(gt_joints)} joints")
    names = [str(i) for i in range(GW.shape[1])] if gt_names is None else list(gt_names)
    index = {n: i for i, n in enumerate(names)}
    valid = GW.sum(axis=1) > 0
    s = GW.sum(axis=1, keepdims=True)
    GW = GW / np.where(s > 0, s, 1.0)
    carriers = np.flatnonzero(GW[valid].max(axis=0) > 0) if valid.any() else np.zeros(0, np.int64)
    if len(carriers) == 0:
        raise RigError("the ground truth has no skin weights")
    Gc = np.where(valid[:, None], GW, 0.0)
    D = bone_carrier_distance(pred_joints, pred_parents, gt_joints, gt_parents, Gc,
                              vertices=vertices, n_samples=p["map_samples"])

    def _gi(x):
        return index[x] if isinstance(x, str) else int(x)

    if pred_to_gt is not None:
        p2g = {int(b): _gi(c) for b, c in pred_to_gt.items()}
    else:
        p2g = {b: int(np.argmin(D[b])) for b in range(nb)}
    scale = 100.0 / L if L else 1.0
    out: dict[str, Any] = {
        "mode": mode,
        "n_valid_vertices": int(valid.sum()),
        "n_gt_carriers": int(len(carriers)),
        "n_pred_bones": nb,
        "pred_to_gt": {b: names[c] for b, c in p2g.items()},
        "pred_to_gt_dist": {b: float(D[b, c] * scale) for b, c in p2g.items()},
    }
    Pv, Gv = PW[valid], GW[valid]
    if filter_gt:
        Gv = filter_weights(Gv, p["min_weight"], p["rel_weight"])
    if mode == "pred2gt":
        M = np.zeros((nb, GW.shape[1]))
        M[list(p2g), list(p2g.values())] = 1.0
        P = filter_weights(Pv @ M, p["min_weight"], p["rel_weight"])
        G = Gv
        reached = set(p2g.values())
        out["gt_carriers_unreached"] = [names[c] for c in carriers if c not in reached]
    else:
        if gt_to_pred is not None:
            g2p = {_gi(c): int(b) for c, b in gt_to_pred.items()}
        else:
            g2p = {int(c): int(np.argmin(D[:, c])) for c in carriers}
        groups = _groups(p2g, g2p, nb)
        MP = np.zeros((nb, len(groups)))
        MG = np.zeros((GW.shape[1], len(groups)))
        for k, (bs, cs) in enumerate(groups):
            MP[bs, k] = 1.0
            MG[cs, k] = 1.0
        P = filter_weights(Pv @ MP, p["min_weight"], p["rel_weight"])
        G = Gv @ MG
        out["gt_to_pred"] = {names[c]: b for c, b in g2p.items()}
        out["groups"] = [{"pred_bones": bs, "gt": [names[c] for c in cs]} for bs, cs in groups]
        out["n_groups"] = len(groups)
    out["precision"], out["recall"], out["avg_l1"] = _prf(P, G)
    return out


# --------------------------------------------------------------------------- ground truth


def default_corpus() -> Path:
    """The rigged ground-truth corpus: ``$RIGJAX_RIGGED_CORPUS`` or ``../shared/corpus/rigged``."""
    env = os.environ.get("RIGJAX_RIGGED_CORPUS")
    return Path(env) if env else CONFIG_DIR.parent.parent / "shared" / "corpus" / "rigged"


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
        rotation that makes the model face the template's +z (from the correspondence config).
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


def correspondence_config(model: str) -> dict[str, Any]:
    """``configs/correspondence/<model>.toml`` as a dict."""
    return read_toml(CORRESPONDENCE_DIR / f"{model}.toml")


def _find_one(folder: Path, pattern: str) -> Path:
    hits = sorted(folder.glob(pattern))
    if len(hits) != 1:
        raise ConfigError(f"{folder}: expected one {pattern}, found {len(hits)}")
    return hits[0]


def load_ground_truth(
    model: str, corpus: str | Path | None = None, gt_select: str | None = None
) -> GroundTruth:
    """Load a ground-truth model of the rigged corpus.

    Parameters
    ----------
    model : corpus folder name (``cesium_man``, ``fox``, ...). With a correspondence config its
        paths, template and joint map are used; without one (``spider``, ``rigged_simple``) the
        folder's single ``*.skeleton.json`` / ``*.bind.obj`` / ``*.weights.npz`` are read and
        ``template`` is None.
    corpus : the ``rigged/`` folder (default :func:`default_corpus`).
    gt_select : ``"weighted"`` (joints with skin weights), ``"weighted_or_rigid"`` (also joints
        carrying rigid parts) or ``"all"``; default from the config, else ``[eval] gt_select``.
    """
    root = Path(corpus) if corpus is not None else default_corpus()
    cfg_path = CORRESPONDENCE_DIR / f"{model}.toml"
    cfg = read_toml(cfg_path) if cfg_path.exists() else {}
    folder = root / model
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such ground-truth model folder")
    skel_path = root / cfg["gt_skeleton"] if "gt_skeleton" in cfg else _find_one(folder, "*.skeleton.json")
    mesh_path = root / cfg["gt_mesh"] if "gt_mesh" in cfg else _find_one(folder, "*.bind.obj")
    w_path = root / cfg["gt_weights"] if "gt_weights" in cfg else _find_one(folder, "*.weights.npz")
    select = gt_select or cfg.get("gt_select") or eval_params()["gt_select"]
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
    corr = {str(k): (None if v in ("", None) else str(v)) for k, v in cfg.get("joints", {}).items()}
    rot_cfg = cfg.get("input_rotation", {})
    rot = rot_cfg.get("matrix")
    if rot is None and "axis" in rot_cfg:
        from .pipeline import rotation_matrix

        rot = rotation_matrix((rot_cfg["axis"], float(rot_cfg["degrees"])))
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
        template=cfg.get("template"),
        correspondence=corr,
        L=float((V.max(0) - V.min(0)).max()),
        all_names=tuple(names),
        all_joints=P,
        attached_pieces=[(kn[r], kn[t]) for r, t in attached],
        input_rotation=None if rot is None else np.asarray(rot, dtype=np.float64),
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
                 params: dict | None = None) -> dict:
    """All metrics of one predicted rig against a ground truth.

    Parameters
    ----------
    pred_joints : (J, 3) joints in the ground truth's frame (input coordinates of ``gt.mesh_path``).
    pred_parents : (J,), pred_names : J template joint names.
    pred_weights : (V, J-1) weights per bind.obj vertex (Pinocchio's bone order), or None.
    gt : :class:`GroundTruth`. params : overrides of ``[eval]``.

    Returns
    -------
    dict: ``L``, ``cd_j2j``, ``cd_j2b``, ``cd_b2b`` (%), ``mapped`` (see :func:`mapped_joint_error`),
    ``skin`` (pred2gt) and ``skin_mutual`` (see :func:`skin_metrics`; None without weights), and
    the counts ``n_pred_joints``, ``n_gt_joints``, ``n_pred_bones``, ``n_gt_bones``.
    """
    p = eval_params(params)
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
        "cd_b2b": cd_b2b(pj, pp, gt.joints, gt.parents, L, step=p["b2b_step"]),
        "mapped": mapped_joint_error(pj, list(pred_names), gt.all_joints, gt.all_names,
                                     gt.correspondence, L),
        "skin": None,
        "skin_mutual": None,
    }
    if pred_weights is not None:
        kw = dict(gt_names=gt.names, vertices=gt.vertices, L=L, params=params)
        args = (pred_weights, pj, pp, gt.weights, gt.joints, gt.parents)
        res["skin"] = skin_metrics(*args, mode="pred2gt", **kw)
        res["skin_mutual"] = skin_metrics(*args, mode="mutual", **kw)
    return res


def _fmt(x, spec="6.2f"):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-".rjust(int(spec.split(".")[0]))
    return format(x, spec)


def format_table(rows: list[dict]) -> str:
    """A plain-text table, one line per row.

    Each row is ``{"model": str, "status": "ok" | message, **evaluate_rig(...)}``; metrics a
    failed row lacks print as ``-`` and its status shows the failure.
    """
    head = f"{'model':<20s} {'CD-J2J':>6s} {'J2B':>6s} {'B2B':>6s} {'mapped':>6s} " \
           f"{'skinP':>6s} {'skinR':>6s} {'L1':>6s}  status"
    lines = [head, "-" * len(head)]
    for r in rows:
        mapped = (r.get("mapped") or {}).get("mean")
        skin = r.get("skin") or {}
        lines.append(
            f"{str(r.get('model', '?')):<20s} {_fmt(r.get('cd_j2j'))} {_fmt(r.get('cd_j2b'))} "
            f"{_fmt(r.get('cd_b2b'))} {_fmt(mapped)} {_fmt(skin.get('precision'), '6.3f')} "
            f"{_fmt(skin.get('recall'), '6.3f')} {_fmt(skin.get('avg_l1'), '6.3f')}  {r.get('status', 'ok')}"
        )
    return "\n".join(lines)


def _row_summary(row: dict) -> dict:
    """A row without the bulky per-bone details, JSON-serialisable."""
    from .pipeline import _jsonable

    return _jsonable(row)


def run_eval(split: str, skeleton=None, config=None, out=None) -> int:
    """Rig every ground-truth model of a split (``configs/splits.toml`` ``[split] rigged``) and
    print the metric table on stdout.

    Parameters
    ----------
    split : ``"dev"`` or ``"test"``. skeleton : template for every model (default: each model's
        correspondence template; a model with neither is skipped). config : passed to
        :func:`rigjax.pipeline.rig`. out : optional path of a JSON file with every row.

    Returns
    -------
    int: 0 when every model was rigged and evaluated, 1 when some row failed.
    """
    from tqdm import tqdm

    from . import pipeline

    sp = splits()
    if split not in sp:
        raise ConfigError(f"configs/splits.toml: no split {split!r}")
    models = list(sp[split].get("rigged", []))
    rows, failed = [], False
    for model in tqdm(models, desc=f"eval {split}", unit="model", file=sys.stderr):
        row: dict[str, Any] = {"model": model}
        try:
            gt = load_ground_truth(model)
            sk = skeleton or gt.template
            if sk is None:
                row["status"] = "skipped: no template (no correspondence config)"
                rows.append(row)
                continue
            r = pipeline.rig(gt.mesh_path, sk, config=config, rotate=gt.input_rotation)
            weights = np.asarray(r.weights, dtype=np.float64)
            idx = np.asarray(r.mesh.input_to_mesh, dtype=np.int64)
            pw = np.where(idx[:, None] >= 0, weights[np.maximum(idx, 0)], 0.0)
            row.update(evaluate_rig(r.joints, r.parents, r.names, pw, gt))
            row["status"] = "ok"
        except RigError as e:
            failed = True
            row["status"] = f"FAILED {type(e).__name__}: {e}"
        rows.append(row)
    print(format_table(rows))
    if out is not None:
        Path(out).write_text(json.dumps([_row_summary(r) for r in rows], indent=1) + "\n")
    return 1 if failed else 0
