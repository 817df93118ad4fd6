"""Rig metrics against a ground truth (pure functions): RigNet's skeleton metrics and skinning metrics.

The runner that loads ground truths and rigs a split is :mod:`rigjax.evaluate`.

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

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .errors import RigError
from .geometry import point_segment_distances
from .params import EvalParams, default_options

__all__ = [
    "sample_bones", "cd_j2j", "cd_j2b", "cd_b2b", "mapped_joint_error", "filter_weights",
    "bone_carrier_distance", "skin_metrics",
]


# --------------------------------------------------------------------------- helpers


def _bones(joints: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) parent ends and (K, 3) child ends of every joint that has a parent."""
    parents = np.asarray(parents, dtype=np.int64)
    child = np.flatnonzero(parents >= 0)
    return joints[parents[child]], joints[child]


def _chamfer(X: np.ndarray, Y: np.ndarray) -> float:
    """Symmetric Chamfer distance: mean of the two one-sided mean nearest-neighbour distances."""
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
    d1 = point_segment_distances(P, ga, gb).min(1).mean()
    d2 = point_segment_distances(G, pa, pb).min(1).mean()
    return 100.0 * 0.5 * (d1 + d2) / L


def cd_b2b(pred_joints, pred_parents, gt_joints, gt_parents, L: float, step: float | None = None) -> float:
    """CD-B2B: bones sampled every ``step * L`` (default ``[eval] b2b_step`` of the packaged
    defaults), symmetric Chamfer of the samples, in % of ``L``."""
    step = default_options().eval.b2b_step if step is None else step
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
    n = int(default_options().eval.map_samples if n_samples is None else n_samples)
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
    d_sg = point_segment_distances(S, ga, gb).reshape(nb, n, ns)                  # pred samples -> segs
    d_gs = point_segment_distances(T, pa, pe).reshape(ns, n, nb).mean(1)          # seg samples -> bones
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
                 params: EvalParams | None = None) -> dict:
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
    params : :class:`~rigjax.params.EvalParams` (``min_weight``, ``rel_weight``, ``map_samples``);
        default ``default_options().eval``.

    Returns
    -------
    dict: ``precision``, ``recall``, ``avg_l1``, ``mode``, ``n_valid_vertices``, ``n_gt_carriers``,
    ``n_pred_bones``, ``pred_to_gt`` {bone: name}, ``pred_to_gt_dist`` {bone: % of L},
    ``gt_carriers_unreached`` (pred2gt) or ``groups`` [{pred_bones, gt}] (mutual).
    """
    if mode not in ("pred2gt", "mutual"):
        raise ValueError(f"mode must be 'pred2gt' or 'mutual', got {mode!r}")
    p = default_options().eval if params is None else params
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
                              vertices=vertices, n_samples=p.map_samples)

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
        Gv = filter_weights(Gv, p.min_weight, p.rel_weight)
    if mode == "pred2gt":
        M = np.zeros((nb, GW.shape[1]))
        M[list(p2g), list(p2g.values())] = 1.0
        P = filter_weights(Pv @ M, p.min_weight, p.rel_weight)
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
        P = filter_weights(Pv @ MP, p.min_weight, p.rel_weight)
        G = Gv @ MG
        out["gt_to_pred"] = {names[c]: b for c, b in g2p.items()}
        out["groups"] = [{"pred_bones": bs, "gt": [names[c] for c in cs]} for bs, cs in groups]
        out["n_groups"] = len(groups)
    out["precision"], out["recall"], out["avg_l1"] = _prf(P, G)
    return out
