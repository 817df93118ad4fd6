"""Discrete weights (nine) by max-margin learning.

An example is a sphere graph, a reduced skeleton and its *good* embedding ``y*`` (a sphere per
reduced joint; :mod:`rigjax.learn.data`). The penalty of an embedding is linear in the weights,
``w . phi(y)`` (``phi`` = the nine unweighted basis sums of :func:`rigjax.search.score_embedding`),
so learning is a structured SVM with margin rescaling (n-slack, cutting planes)::

    min_{w >= 0}  lam |w|^2 + mean_n xi_n + mu mean_n max(0, w . phi(y*_n) - beta budget)
    xi_n = max(0, max_{y in W_n} Delta(y*_n, y) - w . (phi(y) - phi(y*_n)))
    Delta(y*, y) = margin * mean_c l(|x(y_c) - x(y*_c)|)      (l: step [d >= tau] or ramp min(1, d/tau))

The working set ``W_n`` grows by a separation oracle: a **loss-augmented beam search**
(:func:`rigjax.search.best_embeddings` with ``augment``: the beam ranks partial embeddings by
penalty minus their share of ``Delta``), whose last layer is re-ranked by
``Delta - w . (phi(y) - phi(y*))``; the largest violators are added, the prediction first
when it is wrong and violates the margin. Between oracle calls the
loss on the working sets is minimised with optax (projected onto ``w >= 0``; the best iterate of
the inner run is kept). The budget term keeps the good embedding findable: the search discards
totals above the budget, and any weighted single term above the cap (1) rejects a joint;
``w . phi(y*) <= beta budget < 1`` excludes both.

Accuracy (``n_correct``, ``mean_dist``) and the selected iterate are measured on the
**prediction** (the plain search with the current weights; by default the pipeline's own search,
``predict_beam_width = -1``), never on the loss-augmented oracle's embedding, which is pulled
towards wrong embeddings on purpose.

Scale (``scale = "paper"``): the hinge is not scale-invariant (Delta is fixed) and the search's
budget and single-term cap are absolute, so weights learned from a uniform start can drift to
several times the paper's scale, where the good embedding of a new character no longer fits the
budget. With ``scale = "paper"`` the weights are kept on ``w . mean_n phi(y*_n) = paper . mean_n
phi(y*_n)`` (the labels' mean penalty stays the paper weights'): the start is rescaled onto it and
every optax step is projected back (non-negative, rescaled, each weight clipped at ``max_ratio``
times the start's mean, since a basis the labels never pay for is not bounded by the scale).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._x64 import float64
from ..errors import ConfigError, EmbeddingError
from ..geometry import next_pow2
from ..params import DISCRETE_NAMES, EmbeddingParams, default_options
from ..search import best_embeddings, discrete_embed, score_embedding
from ._common import OPTIMIZERS, LearnResult, optimizer
from ._common import progress as progress_bar
from .data import Example


@dataclass(frozen=True)
class DiscreteSettings:
    """Hyper-parameters of :func:`learn_discrete` (``[learn]`` of ``configs/learn/discrete.toml``).

    margin : Delta's scale (penalty units). tau : a joint is correct within ``tau`` of its good
    sphere (normalized units). lam : regulariser. budget_fraction (beta), budget_weight (mu): the
    budget hinge. iterations : oracle rounds; inner_steps, learning_rate, optimizer : the optax
    fit per round. beam_width : the oracle's and the prediction's beam; beam_keep : runners-up
    re-ranked; add_per_iteration : violators added per example and round. delta : ``mean`` |
    ``max`` over the reduced joints; delta_shape : ``step`` | ``ramp``. slack_cap : each slack
    <= slack_cap * margin (a ramp loss; 0 = the convex hinge). source_weights : an example's
    weight in the means by source (default 1). select : ``best`` (the iterate whose prediction
    embeds most examples correctly, then fails fewest, then lies nearest its labels (``mean_dist``),
    then has the lowest loss on the final working sets) | ``last``.
    scale : ``none`` | ``paper``: keep the weighted mean penalty of the labels, ``w . mean phi(y*)``,
    at the paper weights' (the start is rescaled onto it and every optax step projected back by
    rescaling), so the search budget and the single-term cap mean what they mean for the paper's
    weights. delta_joints : ``all`` | ``ends`` (Delta, ``n_correct`` and ``mean_dist`` over the
    reduced skeleton's leaves only: head, hands, feet, tail, the joints an artist rig's "right"
    is judged on; artists' inner joints follow other conventions). max_ratio : with ``scale =
    "paper"``, each weight <= max_ratio * the start's mean weight (0 = no bound).
    predict_beam_width : the prediction's beam; -1 = the pipeline's search
    (``[embedding] beam_width``, exact by default): what rigjax would output.
    """

    margin: float
    tau: float
    lam: float
    budget_fraction: float
    budget_weight: float
    iterations: int
    inner_steps: int
    learning_rate: float
    beam_width: int
    beam_keep: int
    add_per_iteration: int
    optimizer: str = "adam"
    delta: str = "mean"
    delta_shape: str = "step"
    slack_cap: float = 0.0
    source_weights: dict = field(default_factory=dict)
    select: str = "best"
    scale: str = "none"
    delta_joints: str = "all"
    max_ratio: float = 0.0
    predict_beam_width: int = -1

    def __post_init__(self):
        for name, choices in (("delta", ("mean", "max")), ("delta_shape", ("step", "ramp")),
                              ("scale", ("none", "paper")), ("delta_joints", ("all", "ends")),
                              ("select", ("best", "last")), ("optimizer", tuple(OPTIMIZERS))):
            if getattr(self, name) not in choices:
                raise ConfigError(f"[learn] {name} must be one of {', '.join(choices)}, "
                                  f"got {getattr(self, name)!r}")
        for name in ("margin", "tau", "learning_rate"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"[learn] {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("lam", "budget_fraction", "budget_weight", "slack_cap", "max_ratio", "iterations",
                     "inner_steps",
                     "add_per_iteration"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"[learn] {name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("beam_width", "beam_keep"):
            if not getattr(self, name) >= 1:
                raise ConfigError(f"[learn] {name} must be >= 1, got {getattr(self, name)!r}")
        if not self.predict_beam_width >= -1:
            raise ConfigError(f"[learn] predict_beam_width must be >= -1, got {self.predict_beam_width!r}")


# ---------------------------------------------------------------------------------------------------
# the objective


class Pool(NamedTuple):
    """Working sets, padded: phi_good (N, 9), phi (N, K, 9) and delta (N, K) of the competitors,
    mask (N, K) (real competitors), weight (N,) (each example's weight in the means, >= 0)."""

    phi_good: jax.Array
    phi: jax.Array
    delta: jax.Array
    mask: jax.Array
    weight: jax.Array


class Hyper(NamedTuple):
    """lam (regulariser), budget_target (``beta * budget``), budget_weight (``mu``), slack_cap (each
    example's slack is clipped to at most this: a ramp loss, robust to good embeddings no weights
    can separate; ``inf`` = the convex hinge)."""

    lam: float
    budget_target: float
    budget_weight: float
    slack_cap: float = math.inf


@float64
def margin_loss(w, pool: Pool, hyper: Hyper):
    """The regularised structured hinge at weights ``w`` (9,): ``(loss, parts)``, parts = dict of
    ``hinge``, ``budget``, ``reg``, ``xi`` (N,) per-example slacks. JAX, differentiable in w."""
    viol = pool.delta - jnp.einsum("nkd,d->nk", pool.phi - pool.phi_good[:, None, :], w)
    viol = jnp.where(pool.mask, viol, -jnp.inf)
    xi = jnp.minimum(jnp.maximum(0.0, jnp.max(viol, axis=1, initial=-jnp.inf)), hyper.slack_cap)
    n = jnp.maximum(jnp.sum(pool.weight), 1e-12)
    hinge = jnp.sum(pool.weight * xi) / n
    over = jnp.maximum(0.0, pool.phi_good @ w - hyper.budget_target)
    budget = jnp.sum(pool.weight * over) / n
    reg = hyper.lam * jnp.sum(w * w)
    loss = reg + hinge + hyper.budget_weight * budget
    return loss, {"hinge": hinge, "budget": budget, "reg": reg, "xi": xi}


def _project(w, scale):
    """``w >= 0``, then rescaled onto ``w . direction = target`` and clipped at ``w_max`` (the clip can
    leave ``w . direction`` a little below target: a basis the labels never pay for, e.g. ``foot``, is
    not bounded by the scale constraint at all)."""
    w = optax.projections.projection_non_negative(w)
    if scale is None:
        return w
    direction, target, w_max = scale
    return jnp.minimum(w * (target / jnp.maximum(w @ direction, 1e-30)), w_max)


@float64
@partial(jax.jit, static_argnames=("steps", "optimizer_name"))
def fit_weights(w0, pool: Pool, hyper: Hyper, lr, steps: int, optimizer_name: str = "adam", scale=None):
    """Minimise :func:`margin_loss` from ``w0`` by ``steps`` projected optax steps (learning rate
    ``lr`` with cosine decay, ``w >= 0`` after every step). ``scale``: None or ``(direction (9,),
    target, w_max)``: every step is also rescaled onto ``w . direction = target`` (``w0`` should lie
    on it) and clipped at ``w_max`` (``inf``: no clip).
    Returns ``(w, losses (steps,))``, ``w`` the best iterate (its loss <= the loss at ``w0``)."""
    sched = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)
    opt = optimizer(optimizer_name, sched)
    grad = jax.value_and_grad(lambda w: margin_loss(w, pool, hyper)[0])

    def step(carry, _):
        w, state, best_w, best_l = carry
        l, g = grad(w)
        better = l < best_l
        best_w = jnp.where(better, w, best_w)
        best_l = jnp.where(better, l, best_l)
        upd, state = opt.update(g, state, w)
        w = _project(optax.apply_updates(w, upd), scale)
        return (w, state, best_w, best_l), l

    w0 = jnp.asarray(w0, jnp.float64)
    carry = (w0, opt.init(w0), w0, jnp.asarray(jnp.inf))
    (w, _, best_w, best_l), losses = jax.lax.scan(step, carry, None, length=steps)
    l_last = grad(w)[0]
    return jnp.where(l_last < best_l, w, best_w), losses


def _joint_losses(d: np.ndarray, tau: float, shape: str) -> np.ndarray:
    """Per-joint loss of a placement at distance ``d`` from the good one: step or ramp."""
    if shape == "step":
        return (d >= tau).astype(float)
    if shape == "ramp":
        return np.minimum(1.0, d / tau)
    raise ConfigError(f"[learn] delta_shape must be step or ramp, got {shape!r}")


def site_distances(graph, good, sites) -> np.ndarray:
    """(C,) distance between each reduced joint's sphere centre and its good sphere's."""
    return np.linalg.norm(graph.centres[np.asarray(sites)] - graph.centres[np.asarray(good)], axis=1)


def structured_loss(graph, good, sites, tau: float, kind: str = "mean", shape: str = "step",
                    joints=None) -> float:  # fmt: skip
    """Delta / margin in [0, 1] from the per-joint losses ``l_c`` of ``d_c = |x(sites_c) - x(good_c)|``:
    ``step`` ``l_c = [d_c >= tau]`` (0 for an embedding that counts as correct) or ``ramp``
    ``l_c = min(1, d_c / tau)``; aggregated by ``mean`` (or ``max``) over the reduced joints, or
    over those of ``joints`` ((C,) bool, None = all)."""
    r = _joint_losses(site_distances(graph, good, sites), tau, shape)
    if joints is not None:
        r = r[np.asarray(joints, bool)]
    if kind == "mean":
        return float(np.mean(r))
    if kind == "max":
        return float(np.max(r))
    raise ConfigError(f"[learn] delta must be mean or max, got {kind!r}")


def loss_augmentation(graph, good, margin: float, tau: float, kind: str = "mean", shape: str = "step",
                      joints=None):  # fmt: skip
    """(C, n) per-joint share of ``Delta`` for placing joint c at sphere s, for the loss-augmented
    beam (``Delta = sum_c augment[c, site_c]`` exactly when ``kind == "mean"``; ``joints`` as in
    :func:`structured_loss`, the others' share 0); None for ``max``, which does not decompose over
    joints (the beam's last layer is then only re-ranked)."""
    if kind != "mean":
        return None
    good = np.asarray(good)
    sel = np.ones(len(good), bool) if joints is None else np.asarray(joints, bool)
    d = np.linalg.norm(graph.centres[None, :, :] - graph.centres[good][:, None, :], axis=2)  # (C, n)
    return margin * _joint_losses(d, tau, shape) * sel[:, None] / max(int(sel.sum()), 1)


# ---------------------------------------------------------------------------------------------------
# the learner


def _pad_pool(phi_good: np.ndarray, sets: list[dict], weight: np.ndarray) -> Pool:
    N = len(sets)
    K = next_pow2(max([len(s) for s in sets] + [1]))
    phi = np.zeros((N, K, 9))
    delta = np.zeros((N, K))
    mask = np.zeros((N, K), bool)
    for n, s in enumerate(sets):
        for k, (p, d) in enumerate(s.values()):
            phi[n, k], delta[n, k], mask[n, k] = p, d, True
    return Pool(*(jnp.asarray(x) for x in (phi_good, phi, delta, mask, np.asarray(weight, float))))


def delta_joints(ex: Example, s: DiscreteSettings) -> np.ndarray:
    """(C,) bool: the reduced joints Delta counts (``delta_joints``: all, or the template's leaves)."""
    if s.delta_joints == "all":
        return np.ones(ex.reduced.n_joints, bool)
    parents = set(int(p) for p in ex.skeleton.parents)
    return np.array([f not in parents for f in ex.reduced.c_to_f])


def _violators(ex: Example, w: np.ndarray, phi_good: np.ndarray, s: DiscreteSettings, embedding):
    """The separation oracle: the loss-augmented beam's last layer under ``w``, re-ranked by
    ``Delta - w.(phi - phi*)``: [(violation, sites tuple, delta)], largest first (may be empty)."""
    sel = delta_joints(ex, s)
    try:
        found = best_embeddings(
            ex.graph, ex.reduced, k=s.beam_keep, weights=w, beam_width=s.beam_width, params=embedding,
            augment=loss_augmentation(ex.graph, ex.good, s.margin, s.tau, s.delta, s.delta_shape, sel),
        )
    except EmbeddingError:
        return []
    g = float(w @ phi_good)
    out = []
    for sites, pen in found:
        if np.array_equal(sites, ex.good):
            continue
        d = s.margin * structured_loss(ex.graph, ex.good, sites, s.tau, s.delta, s.delta_shape, sel)
        if d <= 0:  # counts as correct: not a competitor
            continue
        out.append((d - (pen - g), tuple(int(x) for x in sites), d))
    out.sort(key=lambda t: -t[0])
    return out


def _predict(ex: Example, w: np.ndarray, beam_width, embedding):
    """The prediction: the plain search's sites with weights ``w`` (None when nothing fits);
    ``beam_width`` None: the pipeline's search."""
    try:
        return discrete_embed(ex.graph, ex.reduced, w, beam_width=beam_width, params=embedding).sites
    except EmbeddingError:
        return None


@float64
def learn_discrete(
    examples: list[Example],
    settings: DiscreteSettings,
    *,
    weights0=None,
    embedding: EmbeddingParams | None = None,
    progress: bool = False,
) -> LearnResult:
    """Max-margin discrete weights (see the module docstring).

    Parameters
    ----------
    examples : training examples (:mod:`rigjax.learn.data`). settings : :class:`DiscreteSettings`.
    weights0 : (9,) start weights; default uniform at the paper's mean weight (with ``scale =
        "paper"`` the start is rescaled onto the scale constraint; ``initial`` is the rescaled one).
    embedding : :class:`~rigjax.params.EmbeddingParams` of the searches (budget, caps), default
        ``default_options().embedding``. progress : a tqdm bar on stderr.

    ``curve[t]`` (t = 0..iterations, the weights after t fits): ``loss``, ``hinge``, ``budget``,
    ``reg`` (on the working sets after adding, before the fit), ``loss_fit`` (after the fit),
    ``n_violators`` (examples with a margin violator: the oracle's beam or the prediction), ``n_correct``
    (examples whose *prediction*, the plain search with these weights, is within tau of the good
    sphere at every reduced joint), ``n_failed`` (no prediction), ``mean_dist`` (of the
    predictions), ``constraints``, ``weights``, ``seconds``.
    """
    s = settings
    t0 = time.perf_counter()
    opts = default_options()
    emb = opts.embedding if embedding is None else embedding
    paper = np.asarray(opts.weights.discrete)
    w = np.full(9, float(np.mean(paper))) if weights0 is None else np.asarray(weights0, float).copy()
    if w.shape != (9,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ConfigError(f"initial discrete weights must be 9 finite numbers >= 0, got {w!r}")
    w_init = w.copy()
    hyper = Hyper(s.lam, s.budget_fraction * emb.budget, s.budget_weight,
                  s.slack_cap * s.margin if s.slack_cap > 0 else math.inf)  # fmt: skip

    excluded, used, phis = {}, [], []
    for ex in examples:
        _, phi = score_embedding(ex.graph, ex.reduced, ex.good, w, params=embedding)
        if np.any(phi >= 0.1 * emb.nomatch):
            bad = [DISCRETE_NAMES[i] for i in np.flatnonzero(phi >= 0.1 * emb.nomatch)]
            excluded[ex.name] = "good embedding hard-rejected (" + ", ".join(bad) + ")"
            continue
        used.append(ex)
        phis.append(phi)
    if not used:
        raise ConfigError("no usable training example (every good embedding is hard-rejected)")
    phi_good = np.asarray(phis)
    weight = np.array([float(s.source_weights.get(ex.source, 1.0)) for ex in used])
    scale = None
    if s.scale == "paper":
        direction = weight @ phi_good / max(float(weight.sum()), 1e-12)
        target = float(paper @ direction)
        if not float(w @ direction) > 0 or not target > 0:
            raise ConfigError("scale = 'paper': the labels' mean penalty is 0 for these weights")
        w = w * (target / float(w @ direction))
        w_init = w.copy()
        w_max = s.max_ratio * float(np.mean(w)) if s.max_ratio > 0 else math.inf
        scale = (jnp.asarray(direction), jnp.asarray(target), jnp.asarray(w_max))
    beam = None if s.predict_beam_width < 0 else s.predict_beam_width
    sets: list[dict] = [dict() for _ in used]
    curve, iterates = [], []
    bar = progress_bar(range(s.iterations + 1), progress, desc="learn discrete", unit="it")
    for it in bar:
        t_it = time.perf_counter()
        n_viol = n_corr = n_fail = 0
        dists = []
        for n, ex in enumerate(used):
            sites = _predict(ex, w, beam, embedding)
            viol = [r for r in _violators(ex, w, phi_good[n], s, embedding) if r[0] > 1e-12]
            if sites is None:
                n_fail += 1
            else:
                d = site_distances(ex.graph, ex.good, sites)
                sel = delta_joints(ex, s)
                dists.append(float(d[sel].mean()))
                n_corr += bool(np.all(d[sel] < s.tau))
                # a wrong prediction is the most direct cutting plane (the heuristic loss-augmented
                # beam can miss it: measured on artist rigs, its last layer sat far above the prediction)
                dl = s.margin * structured_loss(ex.graph, ex.good, sites, s.tau, s.delta, s.delta_shape, sel)
                if dl > 0:
                    _, phi_p = score_embedding(ex.graph, ex.reduced, sites, w, params=embedding)
                    v = dl - float(w @ (phi_p - phi_good[n]))
                    if v > 1e-12 and np.all(phi_p < 0.1 * emb.nomatch):
                        viol.insert(0, (v, tuple(int(x) for x in sites), dl))
            n_viol += bool(viol)
            added = 0
            for _, vs, dl in viol:
                if added >= s.add_per_iteration:
                    break
                if vs in sets[n]:
                    continue
                _, phi = score_embedding(ex.graph, ex.reduced, np.asarray(vs), w, params=embedding)
                if np.any(phi >= 0.1 * emb.nomatch):
                    continue
                sets[n][vs] = (phi, dl)
                added += 1
        pool = _pad_pool(phi_good, sets, weight)
        loss, parts = margin_loss(jnp.asarray(w), pool, hyper)
        row = dict(
            iteration=it,
            loss=float(loss),
            hinge=float(parts["hinge"]),
            budget=float(parts["budget"]),
            reg=float(parts["reg"]),
            n_violators=n_viol,
            n_correct=n_corr,
            n_failed=n_fail,
            n_examples=len(used),
            mean_dist=float(np.mean(dists)) if dists else math.nan,
            constraints=int(sum(len(x) for x in sets)),
            weights=[float(x) for x in w],
        )
        iterates.append(w.copy())
        if it < s.iterations:
            w_new, _ = fit_weights(jnp.asarray(w), pool, hyper, s.learning_rate, s.inner_steps, s.optimizer,
                                   scale)  # fmt: skip
            w = np.asarray(w_new)
            row["loss_fit"] = float(margin_loss(jnp.asarray(w), pool, hyper)[0])
        row["seconds"] = time.perf_counter() - t_it
        curve.append(row)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{row['loss']:.4f}", correct=f"{n_corr}/{len(used)}", viol=n_viol)
    pool = _pad_pool(phi_good, sets, weight)
    final_losses = [float(margin_loss(jnp.asarray(x), pool, hyper)[0]) for x in iterates]
    if s.select == "best":
        def rank(t):  # the prediction first: most right, then nearest its labels, then the loss
            md = curve[t]["mean_dist"]
            return (-curve[t]["n_correct"], curve[t]["n_failed"], math.inf if math.isnan(md) else md,
                    final_losses[t])  # fmt: skip

        chosen = min(range(len(iterates)), key=rank)
    else:
        chosen = len(iterates) - 1
    extra = dict(
        pool=pool,
        hyper=hyper,
        loss_initial=final_losses[0],
        loss_final=final_losses[chosen],
        pool_losses=final_losses,
        selected=chosen,
        scale=None if scale is None else (np.asarray(scale[0]), float(scale[1]), float(scale[2])),
        tau=s.tau,
        margin=s.margin,
    )
    return LearnResult(
        "discrete", iterates[chosen], w_init, curve, [e.name for e in used], excluded,
        time.perf_counter() - t0, extra,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------------
# evaluation


def summarize(rows: list[dict]) -> dict:
    """Totals of :func:`evaluate_discrete` rows: ``n``, ``correct`` (share), ``n_correct``,
    ``failed``, ``mean_dist``, ``joint_error`` (means over the rows that did not fail), ``rows``."""
    ok = [r for r in rows if not r["failed"]]

    def mean(key, rs):
        v = [r[key] for r in rs if not math.isnan(r.get(key, math.nan))]
        return float(np.mean(v)) if v else math.nan

    return dict(
        n=len(rows),
        correct=float(np.mean([r["correct"] for r in rows])) if rows else math.nan,
        n_correct=sum(r["correct"] for r in rows),
        failed=len(rows) - len(ok),
        mean_dist=mean("mean_dist", ok),
        joint_error=mean("joint_error", ok),
        rows=rows,
    )


@float64
def evaluate_discrete(
    examples: list[Example], weights, tau: float, beam_width: int | None = None,
    embedding: EmbeddingParams | None = None,
) -> dict:
    """Embed every example with ``weights`` (9,) (:func:`rigjax.search.discrete_embed`).

    Returns :func:`summarize` of the rows: ``correct`` (share with every reduced joint within
    ``tau`` of its good sphere), ``mean_dist`` (mean over examples of the mean reduced-joint
    distance to the good spheres, failures excluded), ``failed`` (no embedding), ``joint_error``
    (mean full-joint distance to the ground truth where there is one), ``rows`` (per example).
    """
    rows = []
    for ex in examples:
        row = dict(name=ex.name, source=ex.source)
        try:
            emb = discrete_embed(ex.graph, ex.reduced, np.asarray(weights, float), beam_width=beam_width,
                                 params=embedding)  # fmt: skip
        except EmbeddingError as e:
            row.update(failed=True, correct=False, mean_dist=math.nan, joint_error=math.nan, error=str(e))
            rows.append(row)
            continue
        d = site_distances(ex.graph, ex.good, emb.sites)
        je = math.nan
        if ex.gt_joints is not None:
            m = ex.gt_mask
            je = float(np.linalg.norm(emb.joints[m] - ex.gt_joints[m], axis=1).mean())
        row.update(
            failed=False,
            correct=bool(np.all(d < tau)),
            mean_dist=float(d.mean()),
            max_dist=float(d.max()),
            joint_error=je,
            penalty=emb.penalty,
        )
        rows.append(row)
    return summarize(rows)
