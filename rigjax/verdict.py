"""Is this rig trustworthy? Signals of a rig and a verdict ``ok`` / ``doubtful`` with reasons.

Pure functions of arrays: :func:`rig_signals` measures a rig (joints in the template frame,
normalized units), :func:`verdict` compares the signals with thresholds calibrated on the dev
split (``VerdictParams``; benchmarks/bench_trust.py makes the right and wrong rigs).
"""

from __future__ import annotations

import numpy as np

from .geometry import embedding_span
from .params import VerdictParams, default_options

BASIS_NAMES = ("dist", "global_dot", "sym", "double", "foot", "dup", "dot", "extrem", "disjoint")


def bone_samples(joints, parents, per_bone: int = 10) -> np.ndarray:
    """(B * per_bone, 3) points along every bone (both ends excluded)."""
    J = np.asarray(joints, dtype=np.float64)
    t = (np.arange(per_bone) + 0.5) / per_bone
    out = [J[p] + t[:, None] * (J[i] - J[p]) for i, p in enumerate(parents) if p >= 0]
    return np.concatenate(out) if out else np.zeros((0, 3))


def rig_signals(names, parents, joints, vertices, *, symmetric=None, signed_distance=None,
                penalty=None, basis=None, exact=None, front_score=None, axis_gap=None,
                template_gap=None, typical_penalty=None, template=None, mirror_angle=None,
                outside_tolerance: float = 0.005) -> dict:
    """Signals of a rig in the template frame (y up, facing +z, left at -x; normalized units).

    names, parents, joints (J, 3): the skeleton and its joints. vertices (V, 3): the mesh.
    symmetric : (J,) partner index or -1 (Skeleton.symmetric). signed_distance : callable
        (P (n,3)) -> (n,) negative inside (e.g. ``Discretization.field.value``), for the bones'
        share outside the volume. penalty, basis (9,) : the discrete search's. exact : False when
        the search is not proved optimal (beam). front_score : orientation front/back vote sum for
        this frame over its 180-degree partner (rigjax.orient). axis_gap : penalty of the best
        frame with other axes minus this one's. template_gap : fair score gap to the runner-up
        template (rigjax.template_select). typical_penalty : median penalty of right rigs of
        this template (``[template] typical_penalty`` of the options) -> signal ``penalty_ratio``.
        template : the template's name when it was chosen automatically (``skeleton="auto"``): a
        poor fit then means that no template fits the shape (signal ``template``, a str).
        mirror_angle : degrees between the template's x axis and the normal of the mesh's clear
        mirror plane (rigjax.orient.mirror_angle; None without one).
    """
    J = np.asarray(joints, dtype=np.float64)
    V = np.asarray(vertices, dtype=np.float64)
    par = np.asarray(parents)
    s: dict = {}
    ext_v = np.ptp(V, axis=0)
    s["span"] = embedding_span(J, V)
    s["span_height"] = float(np.ptp(J[:, 1]) / max(ext_v[1], 1e-12))
    if signed_distance is not None:
        P = bone_samples(J, par)
        d = np.asarray(signed_distance(P))
        s["outside"] = float(np.mean(d > outside_tolerance)) if len(d) else 0.0
    # Left/right: each l* joint must sit at smaller x than its r* partner (the template's left is
    # -x). Per pair, so a few degrees of yaw in the chosen frame do not look like crossed limbs.
    H = max(ext_v[1], 1e-12)
    index = {n: i for i, n in enumerate(names)}
    cross = [
        max(0.0, J[i, 0] - J[index["r" + n[1:]], 0]) / H
        for n, i in index.items() if len(n) > 1 and n[0] == "l" and "r" + n[1:] in index
    ]
    s["midline_cross"] = float(max(cross)) if cross else 0.0
    if symmetric is not None:
        sym = np.asarray(symmetric)
        asym = []
        for b, a in enumerate(sym):
            if a >= 0 and par[a] >= 0 and par[b] >= 0:
                la = np.linalg.norm(J[a] - J[par[a]])
                lb = np.linalg.norm(J[b] - J[par[b]])
                if la + lb > 0:
                    asym.append(abs(la - lb) / (la + lb))
        s["asymmetry"] = float(max(asym)) if asym else 0.0
    if penalty is not None:
        s["penalty"] = float(penalty)
        if typical_penalty:
            s["penalty_ratio"] = float(penalty) / float(typical_penalty)
    if basis is not None:
        for k, v in zip(BASIS_NAMES, np.asarray(basis, dtype=np.float64)):
            s[f"basis.{k}"] = float(v)
    for k, v in (("exact", exact), ("front_score", front_score), ("axis_gap", axis_gap),
                 ("template_gap", template_gap), ("mirror_angle", mirror_angle)):
        if v is not None:
            s[k] = v if isinstance(v, bool) else float(v)
    if template is not None:
        s["template"] = str(template)
    return s


def verdict(signals: dict, params: VerdictParams | None = None) -> dict:
    """``{"status": "ok" | "doubtful", "reasons": [str, ...]}`` from :func:`rig_signals`."""
    p = default_options().verdict if params is None else params
    s = signals
    reasons = []

    def over(key, limit, what):
        if key in s and s[key] > limit:
            reasons.append(f"{what} ({key} {s[key]:.3g} > {limit:.3g})")

    def under(key, limit, what):
        if key in s and s[key] < limit:
            reasons.append(f"{what} ({key} {s[key]:.3g} < {limit:.3g})")

    over("penalty", p.max_penalty, "the discrete penalty is far above right rigs'")
    over("penalty_ratio", p.max_penalty_ratio,
         "the discrete penalty is far above right rigs' of this template")
    for k, lim in p.max_basis.items():
        over(f"basis.{k}", lim, f"the {k} penalty term is far above right rigs'")
    under("span", p.min_span, "the skeleton spans a small part of the mesh")
    over("outside", p.max_outside, "bones leave the volume")
    over("midline_cross", p.max_midline_cross, "left/right limbs cross the midline")
    over("asymmetry", p.max_asymmetry, "left and right limbs differ in length")
    under("front_score", p.min_front_score, "front and back are hard to tell apart")
    under("axis_gap", p.min_axis_gap, "another up/body axis fits almost as well")
    over("mirror_angle", p.max_mirror_angle,
         "the skeleton's left/right is not across the mesh's mirror plane")
    under("template_gap", p.min_template_gap, "another template fits almost as well")
    if s.get("exact") is False:
        if p.not_exact_is_doubtful:
            reasons.append("the search is not proved optimal")
    poor = s.get("penalty", 0.0) > p.max_penalty or s.get("penalty_ratio", 0.0) > p.max_penalty_ratio
    if poor and "template" in s:
        # The best of every template fits badly (a fish, a snake, a legless body): say that first,
        # rather than only listing the symptoms of the skeleton that was forced in.
        reasons.insert(0, f"no template fits this shape well (best: {s['template']}, penalty "
                          f"{s['penalty']:.3g})")
    return {"status": "doubtful" if reasons else "ok", "reasons": reasons}
