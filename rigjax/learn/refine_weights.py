"""Refinement weights (four) by gradient descent through the refinement solve.

``min_theta mean_n mean_j |refine(theta)_nj - gt_nj|^2`` over ``theta = log w``, with ``jax.grad``
through :func:`rigjax.refine.refine_joints` (the implicit adjoint of its last, tight solve; the
candidate rounds and the continuation before it are constants of the gradient). The gradient is
only locally valid: the argmin may switch minima. The energy's scale does not move its minimiser
(the gradient along ``theta + c`` is zero), so ``theta`` is kept at the paper's mean log-weight.

A solve that did not converge (solver result not successful, or the refinement gave back its
start: zero gradient) says nothing reliable about the gradient: its gradient is dropped from the
mean, counted (``n_dropped``) and named (``dropped``) in the curve. Its loss still counts: it is
what the pipeline would produce.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._x64 import float64
from ..errors import ConfigError, RigError
from ..params import EmbeddingParams, RefineParams, default_options
from ..refine import pad_medial, refine_joints
from ..search import discrete_embed
from ._common import OPTIMIZERS, LearnResult, optimizer
from ._common import progress as progress_bar
from .data import Example


@dataclass(frozen=True)
class RefineSettings:
    """Hyper-parameters of :func:`learn_refine` (``[learn]`` of ``configs/learn/refine.toml``):
    ``iterations``, ``learning_rate`` and ``optimizer`` (on log-weights), ``fix_scale`` (keep the
    mean log-weight at the paper's), ``select`` (``best``: lowest loss | ``last``)."""

    iterations: int
    learning_rate: float
    optimizer: str = "adam"
    fix_scale: bool = True
    select: str = "best"

    def __post_init__(self):
        if self.optimizer not in OPTIMIZERS:
            names = ", ".join(OPTIMIZERS)
            raise ConfigError(f"[learn] optimizer must be one of {names}, got {self.optimizer!r}")
        if self.select not in ("best", "last"):
            raise ConfigError(f"[learn] select must be best or last, got {self.select!r}")
        if not self.iterations >= 0:
            raise ConfigError(f"[learn] iterations must be >= 0, got {self.iterations!r}")
        if not self.learning_rate > 0:
            raise ConfigError(f"[learn] learning_rate must be > 0, got {self.learning_rate!r}")


class RefineEval(NamedTuple):
    """One example's refinement at some log-weights: ``loss`` (mean squared joint error over the
    ground-truth joints, normalized units^2), ``grad`` (4,) d loss / d theta, ``joints`` (J, 3)
    refined, ``result`` (the last solve's optimistix result code, 0 = successful), ``converged``
    (successful, kept its solution and a finite gradient: the gradient may be used)."""

    loss: float
    grad: np.ndarray
    joints: np.ndarray
    result: int
    converged: bool


# ---------------------------------------------------------------------------------------------------
# starts: the discrete embeddings, cached by value (example key, weights, beam, embedding params)

_STARTS: OrderedDict = OrderedDict()
_STARTS_SIZE = 128


def clear_starts() -> None:
    """Forget the cached refinement starts."""
    _STARTS.clear()


@float64
def refine_start(
    ex: Example,
    discrete_weights=None,
    beam_width: int | None = None,
    embedding: EmbeddingParams | None = None,
) -> np.ndarray:
    """(J, 3) the discrete embedding's full-skeleton joints (start of refinement) with
    ``discrete_weights`` (9,) (default the paper's); cached when the example has a ``key``."""
    w = default_options().weights.discrete if discrete_weights is None else discrete_weights
    w = np.asarray(w, dtype=np.float64)
    key = None if ex.key is None else (ex.key, w.tobytes(), beam_width, embedding)
    if key is not None and key in _STARTS:
        _STARTS.move_to_end(key)
        return _STARTS[key]
    emb = discrete_embed(ex.graph, ex.reduced, w, beam_width=beam_width, params=embedding)
    joints = np.asarray(emb.joints)
    if key is not None:
        _STARTS[key] = joints
        while len(_STARTS) > _STARTS_SIZE:
            _STARTS.popitem(last=False)
    return joints


# ---------------------------------------------------------------------------------------------------
# loss and gradient of one example


@partial(jax.jit, static_argnames=("parents", "symmetric", "params"))
def _refine_loss_grad(theta, joints0, template, field_, medial, gt, mask, parents, symmetric, params):
    def loss(th):
        w = jnp.exp(th)
        j, rep = refine_joints(joints0, template, parents, symmetric, field_, medial, w, params=params)
        d2 = jnp.sum((j - gt) ** 2, axis=-1)
        return jnp.sum(jnp.where(mask, d2, 0.0)) / jnp.maximum(jnp.sum(mask), 1), (j, rep)

    (value, (j, rep)), g = jax.value_and_grad(loss, has_aux=True)(theta)
    return value, g, j, rep["result"], rep["returned_start"]


@float64
def refine_loss(ex: Example, theta, joints0=None, params: RefineParams | None = None) -> RefineEval:
    """:class:`RefineEval` of one example at log-weights ``theta`` (4,): the loss after
    :func:`rigjax.refine.refine_joints` from ``joints0`` (default :func:`refine_start`) with the
    refinement parameters ``params`` (default ``default_options().refine``, the pipeline's), and its
    gradient (implicit adjoint)."""
    if ex.disc is None or ex.gt_joints is None:
        raise ConfigError(f"{ex.name}: refinement learning needs a discretization and ground truth")
    params = default_options().refine if params is None else params
    j0 = refine_start(ex) if joints0 is None else joints0
    sk = ex.skeleton
    v, g, j, res, returned_start = _refine_loss_grad(
        jnp.asarray(theta, jnp.float64),
        jnp.asarray(j0, jnp.float64),
        jnp.asarray(sk.scaled_positions, jnp.float64),
        ex.disc.field,
        pad_medial(ex.disc.medial.centres, k=params.candidates),
        jnp.asarray(ex.gt_joints, jnp.float64),
        jnp.asarray(ex.gt_mask),
        tuple(sk.parents),
        tuple(sk.symmetric),
        params,
    )
    g = np.asarray(g)
    res = int(res)
    converged = res == 0 and not bool(returned_start) and bool(np.all(np.isfinite(g)))
    return RefineEval(float(v), g, np.asarray(j), res, converged)


# ---------------------------------------------------------------------------------------------------
# the learner


def _usable(examples: list[Example]) -> tuple[list[Example], dict[str, str]]:
    used, excluded = [], {}
    for ex in examples:
        if ex.disc is None or ex.gt_joints is None:
            excluded[ex.name] = "no discretization or ground truth"
        else:
            used.append(ex)
    return used, excluded


@float64
def learn_refine(
    examples: list[Example],
    settings: RefineSettings,
    *,
    weights0=None,
    refine: RefineParams | None = None,
    progress: bool = False,
) -> LearnResult:
    """Refinement weights (4,) by gradient descent on log-weights (see the module docstring).

    Parameters
    ----------
    examples : each starts from its discrete embedding with the paper's weights.
    settings : :class:`RefineSettings`. weights0 : (4,) start weights, default the paper's.
    refine : :class:`~rigjax.params.RefineParams` of the solve, default ``default_options().refine``
        (the pipeline's). progress : a tqdm bar on stderr.

    ``curve[t]``: ``loss`` (mean squared joint error over every example, normalized units^2),
    ``rmse``, ``grad_norm`` (of the mean gradient over the converged solves), ``n_dropped`` and
    ``dropped`` (solves whose gradient was left out: not converged; no step when all are),
    ``weights``, ``seconds``.
    """
    s = settings
    t0 = time.perf_counter()
    paper = np.asarray(default_options().weights.refine)
    w0 = paper.copy() if weights0 is None else np.asarray(weights0, float).copy()
    if w0.shape != (4,) or not np.all(np.isfinite(w0)) or np.any(w0 <= 0):
        raise ConfigError(f"initial refinement weights must be 4 finite numbers > 0, got {w0!r}")
    theta = np.log(w0)
    anchor = float(np.mean(np.log(paper)))
    if s.fix_scale:
        theta = theta - theta.mean() + anchor
    opt = optimizer(s.optimizer, s.learning_rate)
    used, excluded = _usable(examples)
    if not used:
        raise ConfigError("no usable refinement example (need a discretization and ground truth)")
    state = opt.init(jnp.asarray(theta))
    curve, thetas = [], []
    bar = progress_bar(range(s.iterations + 1), progress, desc="learn refine", unit="it")
    for it in bar:
        t_it = time.perf_counter()
        vals, grads, dropped = [], [], []
        for ex in used:
            r = refine_loss(ex, theta, params=refine)
            vals.append(r.loss)
            if r.converged:
                grads.append(r.grad)
            else:
                dropped.append(ex.name)
        loss = float(np.mean(vals))
        g = np.mean(grads, axis=0) if grads else np.zeros(4)
        curve.append(
            dict(
                iteration=it,
                loss=loss,
                rmse=math.sqrt(loss),
                grad_norm=float(np.linalg.norm(g)),
                n_dropped=len(dropped),
                dropped=dropped,
                weights=[float(x) for x in np.exp(theta)],
            )
        )
        thetas.append(theta.copy())
        if it < s.iterations and grads:
            upd, state = opt.update(jnp.asarray(g), state, jnp.asarray(theta))
            theta = np.asarray(optax.apply_updates(jnp.asarray(theta), upd))
            if s.fix_scale:
                theta = theta - theta.mean() + anchor
        curve[-1]["seconds"] = time.perf_counter() - t_it
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(rmse=f"{math.sqrt(loss):.4f}", dropped=len(dropped))
    chosen = int(np.argmin([c["loss"] for c in curve])) if s.select == "best" else len(curve) - 1
    return LearnResult(
        "refine", np.exp(thetas[chosen]), w0, curve, [e.name for e in used], excluded,
        time.perf_counter() - t0, dict(selected=chosen),
    )  # fmt: skip


@float64
def evaluate_refine(examples: list[Example], weights, params: RefineParams | None = None) -> dict:
    """Refine every example (from its paper-weight discrete embedding) with ``weights`` (4,).

    Returns dict: ``n``, ``failed``, ``rmse`` (root mean squared joint error over all examples,
    normalized units), ``mean_error`` (mean joint distance), ``start_error`` (the same before
    refinement), ``unconverged`` (solves not converged), ``rows``."""
    theta = np.log(np.asarray(weights, float))
    rows = []
    for ex in _usable(examples)[0]:
        try:
            r = refine_loss(ex, theta, params=params)
        except RigError as e:
            rows.append(dict(name=ex.name, source=ex.source, failed=True, error=str(e)))
            continue
        m = ex.gt_mask
        j0 = refine_start(ex)
        rows.append(
            dict(
                name=ex.name,
                source=ex.source,
                failed=False,
                mse=r.loss,
                result=r.result,
                converged=r.converged,
                mean_error=float(np.linalg.norm(r.joints[m] - ex.gt_joints[m], axis=1).mean()),
                start_error=float(np.linalg.norm(j0[m] - ex.gt_joints[m], axis=1).mean()),
            )
        )
    ok = [r for r in rows if not r["failed"]]
    return dict(
        n=len(rows),
        failed=len(rows) - len(ok),
        unconverged=sum(not r["converged"] for r in ok),
        rmse=math.sqrt(np.mean([r["mse"] for r in ok])) if ok else math.nan,
        mean_error=float(np.mean([r["mean_error"] for r in ok])) if ok else math.nan,
        start_error=float(np.mean([r["start_error"] for r in ok])) if ok else math.nan,
        rows=rows,
    )
