"""``--skeleton auto``: embed several templates (each in its own best frame) and rank them.

Measured on dev (42 humanoid / four-legged models, benchmarks/bench_trust.py): the raw discrete
penalty picks the right family (human vs quadruped/horse) on 41/42, the penalty divided by the
template's median right-rig penalty on 37/42 (it favours the quadruped on badly fitting multi-part
humans, where both templates score ~0.5). The human (7 reduced joints) and quadruped (8) are close
in size, so the raw penalty is the default score (``normalize=False``); the normalised one is kept
as an option for templates of very different sizes. horse and quadruped are near ties on every
four-legged dev model: the ranking reports both.
"""

from __future__ import annotations

import numpy as np

from .errors import EmbeddingError
from .geometry import embedding_span, foot_lift
from .orient import OrientResult, orient, rotate_points
from .params import OrientParams, TemplateParams, default_options
from .search import discrete_embed


def template_score(name: str, penalty: float, params: TemplateParams | None = None) -> float:
    """The template's score (lower is better; inf if nothing fits): its penalty, or with
    ``normalize`` the penalty relative to right rigs of the template."""
    params = default_options().template if params is None else params
    if not np.isfinite(penalty):
        return np.inf
    if not params.normalize:
        return float(penalty)
    typ = dict(params.typical_penalty).get(name, 0.03)
    return float(max(penalty, params.min_penalty) / typ)


def embedding_foot_lift(embedding, reduced, radii, vertices) -> float | None:
    """:func:`rigjax.geometry.foot_lift` of a discrete embedding (a rigjax.search.Embedding of
    ``reduced``, joints in the frame of ``vertices``): each foot measured from the bottom of its
    sphere (``radii`` (n,) of the graph searched), where the foot meets the ground."""
    full = reduced.full
    clearance = np.zeros(len(full.names))
    for c, f in enumerate(reduced.c_to_f):
        if full.feet[f]:
            clearance[f] = float(np.asarray(radii)[int(embedding.sites[c])])
    return foot_lift(embedding.joints, full.feet, vertices, clearance)


def template_fit(result, reduced, vertices, radii) -> tuple[float, float | None]:
    """(span, foot lift) of a template's embedding (:func:`rigjax.geometry.embedding_span`,
    :func:`embedding_foot_lift`), the inputs of :func:`rank_templates`' span and ground rules.
    ``result``: an OrientResult (measured in its frame) or an Embedding (in the frame of
    ``vertices``) of ``reduced``; ``radii`` (n,) of the graph searched."""
    if isinstance(result, OrientResult):
        emb, V = result.embedding, rotate_points(vertices, result.R)
    else:
        emb, V = result, vertices
    return embedding_span(emb.joints, V), embedding_foot_lift(emb, reduced, radii, V)


def rank_templates(results: dict, params: TemplateParams | None = None,
                   spans: dict | None = None, lifts: dict | None = None) -> list[dict]:
    """Rank ``{template name: penalty}`` (each template's best discrete penalty, e.g. from
    :func:`rigjax.orient.orient`): ``[{"template", "penalty", "score", "span", "foot_lift"}, ...]``,
    best first.

    ``spans``: ``{template name: span}`` of each template's embedding
    (:func:`rigjax.geometry.embedding_span`). When
    the best-scoring template has collapsed into a part of the mesh (span < ``[template] min_span``)
    and a template that spans it scores within ``span_tie_gap``, the spanning one ranks first: a near
    tie in penalty is decided by which template describes the whole character (dev: the stegosaurus,
    human 0.360 with span 0.37 against quadruped 0.394 with span 0.61; right rigs span >= 0.72, and no
    other dev choice changes, benchmarks/bench_trust_e2e.py). ``lifts``: ``{template name: foot
    lift}`` (:func:`rigjax.geometry.foot_lift`; None: no feet). Before that, a best template whose
    feet are off the ground (lift above ``[template] max_foot_lift``) ranks after the best one
    standing on it unless it scores below ``ground_overrule`` times that one's: the Foot term of
    the 2007 penalty is too light to keep a human from standing a quadruped on its tail (dev: the
    stegosaurus in random frames, human 0.30 with its highest foot at 20% of the height, quadruped
    0.39 on the ground). A variant of a template
    (``[template] variants``) ranks first only when its score is below ``1 - variant_margin`` times
    its base's (and the base has not collapsed where the variant spans)."""
    p = default_options().template if params is None else params
    spans, lifts = spans or {}, lifts or {}
    rows = [
        dict(template=k, penalty=float(v), score=template_score(k, v, p), span=spans.get(k),
             foot_lift=lifts.get(k))
        for k, v in results.items()
    ]
    rows.sort(key=lambda r: r["score"])

    def grounded(r) -> bool:
        return r["foot_lift"] is None or r["foot_lift"] <= p.max_foot_lift

    if rows and not grounded(rows[0]):
        top = rows[0]
        i = next((i for i, r in enumerate(rows) if grounded(r) and np.isfinite(r["score"])), None)
        if i is not None and not top["score"] < p.ground_overrule * rows[i]["score"]:
            rows.insert(0, rows.pop(i))
    best = rows[0] if rows else None
    if best is not None and best["span"] is not None and best["span"] < p.min_span:
        for i, r in enumerate(rows[1:], start=1):
            if r["score"] - best["score"] > p.span_tie_gap:
                break
            if r["span"] is not None and r["span"] >= p.min_span and (grounded(r) or not grounded(best)):
                rows.insert(0, rows.pop(i))
                break
    # A variant (the horse varies the quadruped) ranks first only when it beats its base by more
    # than a penalty changes between frames of one character: otherwise the choice between them
    # is noise, and the same character turned would get the other one.
    base = dict(p.variants).get(rows[0]["template"]) if rows else None
    i = next((i for i, r in enumerate(rows) if r["template"] == base), None)
    if i is not None and np.isfinite(rows[i]["score"]):
        top, b = rows[0], rows[i]
        collapsed = b["span"] is not None and b["span"] < p.min_span and (top["span"] or 0.0) >= p.min_span
        if not top["score"] < (1.0 - p.variant_margin) * b["score"] and not collapsed:
            rows.insert(0, rows.pop(i))
    return rows


def relevant_below(scores, params: TemplateParams | None = None, verdict=None,
                   lifts: dict | None = None) -> float:
    """The penalty below which a further template's frames can still matter, given the ``scores``
    of the templates already embedded (an iterable of floats, or ``{name: score}`` with ``lifts``
    ``{name: foot lift}`` as in :func:`rank_templates`): the best of them plus the margins that
    decide anything about a close template (the span tie of :func:`rank_templates`, the variant
    margin or the verdict's ``min_template_gap``, whichever is largest) and, should that template
    win, the verdict's ``min_axis_gap`` on its own runner-up frame. A template whose feet are off
    the ground reaches up to its score over ``ground_overrule`` (a template standing on the ground
    wins below that). A template whose best frame scores above it loses with a gap no verdict
    threshold sees; ``inf`` with no finite score or with normalised scores (not in penalty units)."""
    p = default_options().template if params is None else params
    v = default_options().verdict if verdict is None else verdict
    lifts = lifts or {}
    items = scores.items() if isinstance(scores, dict) else ((None, x) for x in scores)
    reach = []
    for name, x in items:
        if not np.isfinite(x):
            continue
        x = float(x)
        r = x + max(p.span_tie_gap, v.min_template_gap, p.variant_margin * x)
        lift = lifts.get(name)
        if lift is not None and lift > p.max_foot_lift:
            r = max(r, x / p.ground_overrule)
        reach.append(r)
    if not reach or p.normalize:
        return np.inf
    return min(reach) + v.min_axis_gap


def select_template(graph, vertices, templates: dict, weights=None, *, orient_frame: bool = True,
                    params: TemplateParams | None = None, orient_params: OrientParams | None = None,
                    embed_params=None, mirror=None):
    """Embed each template (a ``{name: ReducedSkeleton}``), with its own orientation search when
    ``orient_frame``, and rank them. Returns ``(ranking, {name: OrientResult or Embedding})``;
    ``ranking[0]["template"]`` is the choice and ``ranking[0]["score"] - ranking[1]["score"]`` the
    margin (see rigjax.verdict ``template_gap``). ``mirror``: the mesh's
    :func:`rigjax.orient.mirror_plane`, for the orientation searches (see :func:`rigjax.orient.orient`)."""
    out, pens, spans, lifts = {}, {}, {}, {}
    for name, red in templates.items():
        try:
            if orient_frame:
                r = orient(graph, red, vertices, weights, params=orient_params, embed_params=embed_params,
                           mirror=mirror)
            else:
                r = discrete_embed(graph, red, weights, params=embed_params, fallback=False)
            pens[name] = r.penalty
            spans[name], lifts[name] = template_fit(r, red, vertices, graph.radii)
            out[name] = r
        except EmbeddingError:
            pens[name] = np.inf
    return rank_templates(pens, params, spans, lifts), out
