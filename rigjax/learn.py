"""Relearning the penalty weights: discrete weights by max-margin, refinement weights by gradient.

**Discrete (nine weights).** An example is a sphere graph, a reduced skeleton and its *good*
embedding ``y*`` (a sphere per reduced joint): procedural characters (the candidate sphere nearest
to each reduced joint's ground truth), the original's dev embeddings (``X_discrete.txt``, mapped to
our spheres by nearest centre) or rigged dev models (ground truth through the correspondence). The
penalty of an embedding is linear in the weights, ``w . phi(y)`` (``phi`` = the nine unweighted
basis sums of :func:`rigjax.search.score_embedding`), so learning is a structured SVM with margin
rescaling (n-slack, cutting planes)::

    min_{w >= 0}  lam |w|^2 + mean_n xi_n + mu mean_n max(0, w . phi(y*_n) - beta budget)
    xi_n = max(0, max_{y in W_n} Delta(y*_n, y) - w . (phi(y) - phi(y*_n)))
    Delta(y*, y) = margin * mean_c min(1, |x(y_c) - x(y*_c)| / tau)

The working set ``W_n`` grows by a separation oracle: a **loss-augmented beam search**
(:func:`rigjax.search.best_embeddings` with ``augment``: the beam ranks partial embeddings by
penalty minus their share of ``Delta``), whose last layer is re-ranked by
``Delta - w . (phi(y) - phi(y*))``; the largest violators are added. Between oracle calls the
loss on the working sets is minimised with optax (projected onto ``w >= 0``; the best iterate of
the inner run is kept). The budget term keeps the good embedding findable: the search discards
totals above the budget, and any weighted single term above the cap (1) rejects a joint; ``w . phi(y*) <= beta
budget < 1`` excludes both.

**Refinement (four weights).** ``min_theta mean_n mean_j |refine(theta)_nj - gt_nj|^2`` over
``theta = log w`` with ``jax.grad`` through :func:`rigjax.refine.refine_joints` (implicit adjoint;
only locally valid: the argmin may switch minima). The energy's scale does not move its minimiser
(the gradient along ``theta + c`` is zero), so ``theta`` is kept at the paper's mean log-weight.

Data come from the **dev** split only (``configs/splits.toml``); a test name is a ConfigError.
Hyper-parameters: ``configs/learn/discrete.toml``, ``configs/learn/refine.toml``. Units: normalized
(the mesh's longest side 0.9).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from functools import cache, partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._config import CONFIG_DIR, penalty_weights, read_toml, splits, stage_params
from .errors import ConfigError, EmbeddingError, RigError

#: Basis names (the order of the nine discrete weights) and the four refinement weights.
DISCRETE_NAMES = ("dist", "global_dot", "sym", "double", "foot", "dup", "dot", "extrem", "disjoint")
REFINE_NAMES = ("surface", "length", "orientation", "symmetry")
#: Default learning configurations.
LEARN_DIR = CONFIG_DIR / "learn"


# ---------------------------------------------------------------------------------------------------
# configuration


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: str | Path, variant: str | None = None, overrides: dict | None = None) -> dict:
    """A learning configuration: the TOML at ``path``, its ``[variant]`` section (e.g. ``small``)
    merged over it, then ``overrides`` (nested dict, same sections). ConfigError on problems."""
    cfg = read_toml(path)
    if variant:
        if not isinstance(cfg.get(variant), dict):
            raise ConfigError(f"{path}: no variant section [{variant}]")
        cfg = _merge(cfg, cfg[variant])
    if overrides:
        cfg = _merge(cfg, overrides)
    cfg["_path"] = str(path)
    return cfg


def _get(cfg: dict, section: str, key: str, kind=None, default=None):
    sec = cfg.get(section, {})
    if not isinstance(sec, dict):
        raise ConfigError(f"{cfg.get('_path', '<config>')}: [{section}] must be a table")
    if key not in sec:
        if default is None:
            raise ConfigError(f"{cfg.get('_path', '<config>')}: [{section}] {key} is missing")
        return default
    v = sec[key]
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if kind is not None and not isinstance(v, kind):
        name = getattr(kind, "__name__", str(kind))
        raise ConfigError(f"{cfg.get('_path', '<config>')}: [{section}] {key} must be {name}, got {v!r}")
    return v


def paper_weights() -> dict[str, np.ndarray]:
    """The paper's weights (``configs/penalties/pinocchio2007.toml``): discrete (9,), refine (4,)."""
    w = penalty_weights()
    return {"discrete": np.asarray(w["discrete"]), "refine": np.asarray(w["refine"])}


# ---------------------------------------------------------------------------------------------------
# examples


@dataclass(frozen=True, eq=False)
class Example:
    """One character to learn from or evaluate on.

    Attributes
    ----------
    name : str, e.g. ``"biped-3"``, ``"Model1"``, ``"fox"``. source : ``procedural`` | ``reference``
        | ``rigged``.
    skeleton : Skeleton; reduced : ReducedSkeleton; graph : Graph (normalized units).
    good : (C,) int64, the good sphere of each reduced joint (a candidate of that joint).
    target : (C, 3) float64, where the good reduced joints should be (before snapping to spheres).
    gt_joints : (J, 3) float64 full-skeleton ground truth (normalized) or None; gt_mask : (J,) bool.
    disc : Discretization or None (needed for refinement).
    """

    name: str
    source: str
    skeleton: Any
    reduced: Any
    graph: Any
    good: np.ndarray
    target: np.ndarray
    gt_joints: np.ndarray | None = None
    gt_mask: np.ndarray | None = None
    disc: Any = None
    info: dict = field(default_factory=dict)


@cache
def _skeleton(name: str):
    from .skeleton import load_skeleton, reduce_skeleton

    s = load_skeleton(name)
    return s, reduce_skeleton(s)


def _snap(graph, reduced, target: np.ndarray) -> np.ndarray:
    """(C,) the candidate sphere of each reduced joint nearest to ``target`` (C, 3)."""
    from .search import candidate_sites

    cands = candidate_sites(graph, reduced)
    X = graph.centres
    return np.array([int(c[np.argmin(np.linalg.norm(X[c] - t, axis=1))]) for c, t in zip(cands, target)])


def _make(name, source, skel_name, disc, gt_full=None, mask=None, target=None, graph=None, info=None):
    skel, red = _skeleton(skel_name)
    graph = disc.graph if graph is None else graph
    if target is None:
        target = np.asarray(gt_full)[list(red.c_to_f)]
    good = _snap(graph, red, target)
    return Example(
        name, source, skel, red, graph, good, np.asarray(target, float), gt_full, mask, disc, info or {}
    )


_CACHE: dict = {}


def clear_cache() -> None:
    """Forget the examples (discretizations), start embeddings and padded medial samples kept by
    this module (they are reused across learners and evaluations in one process)."""
    _CACHE.clear()


def _cached(key, make):
    if key not in _CACHE:
        _CACHE[key] = make()
    return _CACHE[key]


def procedural_example(kind: str, seed: int, variation: float | None = None) -> Example:
    """A procedural ``biped`` / ``quadruped`` (``rigjax.procedural``) with its ground truth."""
    from .procedural import make_biped, make_quadruped
    from .spheres import discretize

    def make():
        maker = {"biped": make_biped, "quadruped": make_quadruped}.get(kind)
        if maker is None:
            raise ConfigError(f"procedural kind must be biped or quadruped, got {kind!r}")
        ch = maker(seed=int(seed), variation=variation)
        mesh = ch.to_mesh()
        gt = ch.normalized_joints(mesh)
        return _make(
            f"{kind}-{seed}", "procedural", ch.skeleton, discretize(mesh), gt, np.ones(len(gt), bool)
        )

    return _cached(("procedural", kind, int(seed), variation), make)


def _dev(kind: str, names: list[str]) -> list[str]:
    dev = splits().get("dev", {}).get(kind, [])
    test = splits().get("test", {}).get(kind, [])
    for n in names:
        if n in test or n not in dev:
            raise ConfigError(
                f"{n!r} is not a dev {kind} name (configs/splits.toml): never learn on test data"
            )
    return list(names)


def _shared() -> Path:
    return CONFIG_DIR.parent.parent / "shared"


def reference_example(name: str, graph_kind: str = "ours", shared: str | Path | None = None) -> Example:
    """The original's dev embedding ``X_discrete.txt`` as the good embedding (human skeleton).

    ``graph_kind``: ``"ours"`` (discretize the mesh, map the original's spheres to our nearest
    candidate) or ``"original"`` (its own spheres and graph edges; no refinement data).
    """
    from .graph import graph_from_edges
    from .mesh import load_mesh
    from .spheres import discretize

    _dev("reference", [name])
    root = Path(shared) if shared is not None else _shared()
    ref = root / "reference" / "pinocchio"

    def make():
        try:
            S = np.loadtxt(ref / f"{name}_spheres.txt", ndmin=2)
            sites = {}
            for line in open(ref / f"{name}_discrete.txt"):
                t = line.split()
                if t and t[0] == "c":
                    sites[int(t[1])] = int(t[2])
        except OSError as e:
            raise ConfigError(f"reference {name!r}: cannot read {ref} ({e.strerror})") from None
        target = S[[sites[c] for c in sorted(sites)], :3]
        if graph_kind == "original":
            E = np.loadtxt(ref / f"{name}_graph_edges.txt", dtype=np.int64, ndmin=2)
            g = graph_from_edges(S[:, :3], S[:, 3], E)
            return _make(name, "reference", "human", None, target=target, graph=g)
        if graph_kind != "ours":
            raise ConfigError(f"reference_graph must be 'ours' or 'original', got {graph_kind!r}")
        meshes = [m for m in splits()["dev"]["meshes"] if Path(m).stem == name]
        if not meshes:
            raise ConfigError(f"reference {name!r}: no dev mesh of that name in configs/splits.toml")
        disc = discretize(load_mesh(root / "corpus" / meshes[0]))
        return _make(name, "reference", "human", disc, target=target)

    return _cached(("reference", name, graph_kind, str(root)), make)


def _rotation(spec: dict) -> np.ndarray | None:
    if "matrix" in spec:
        return np.asarray(spec["matrix"], dtype=np.float64)
    if "axis" not in spec:
        return None
    a = math.radians(float(spec.get("degrees", 0.0)))
    c, s = math.cos(a), math.sin(a)
    i = "xyz".index(spec["axis"].lstrip("+-"))
    j, k = (i + 1) % 3, (i + 2) % 3
    R = np.eye(3)
    R[j, j], R[j, k], R[k, j], R[k, k] = c, -s, s, c
    return R


def rigged_example(name: str) -> Example:
    """A rigged dev model (``rigjax.evaluate.load_ground_truth``): its template joints through the
    correspondence; a model with an ``[input_rotation]`` is rotated to face +z first."""
    from .evaluate import correspondence_config, load_ground_truth
    from .mesh import load_mesh, mesh_from_arrays
    from .spheres import discretize

    _dev("rigged", [name])

    def make():
        gt = load_ground_truth(name)
        if gt.template is None:
            raise ConfigError(f"rigged {name!r}: no template in its correspondence config")
        skel, red = _skeleton(gt.template)
        mesh = load_mesh(gt.mesh_path)
        pos = {n: p for n, p in zip(gt.all_names, gt.all_joints)}
        J = np.zeros((skel.n_joints, 3))
        mask = np.zeros(skel.n_joints, bool)
        for i, jn in enumerate(skel.names):
            g = gt.correspondence.get(jn)
            if g is not None and g in pos:
                J[i], mask[i] = pos[g], True
        J = mesh.to_normalized(J)
        R = _rotation(correspondence_config(name).get("input_rotation", {}))
        if R is not None:
            c = 0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0))
            mesh = mesh_from_arrays((mesh.vertices - c) @ R.T + c, mesh.faces, source=str(gt.mesh_path))
            J = mesh.to_normalized((J - c) @ R.T + c)
        if not mask[list(red.c_to_f)].all():
            raise ConfigError(f"rigged {name!r}: a reduced joint has no ground-truth correspondence")
        return _make(name, "rigged", gt.template, discretize(mesh), J, mask, info={"rotated": R is not None})

    return _cached(("rigged", name), make)


def build_examples(data: dict, progress: bool = False) -> list[Example]:
    """Examples from a ``[data]``-like table: ``sources`` (procedural, reference, rigged),
    ``biped_seeds``, ``quadruped_seeds``, ``variation``, ``reference`` (names; empty = every dev
    reference), ``reference_graph``, ``rigged`` (dev model names)."""
    sources = data.get("sources", ["procedural"])
    todo = []
    for s in sources:
        if s == "procedural":
            var = data.get("variation")
            todo += [(procedural_example, ("biped", k, var)) for k in data.get("biped_seeds", [])]
            todo += [(procedural_example, ("quadruped", k, var)) for k in data.get("quadruped_seeds", [])]
        elif s == "reference":
            names = data.get("reference") or splits()["dev"]["reference"]
            todo += [(reference_example, (n, data.get("reference_graph", "ours"))) for n in names]
        elif s == "rigged":
            todo += [(rigged_example, (n,)) for n in data.get("rigged", [])]
        else:
            raise ConfigError(f"unknown data source {s!r} (procedural, reference, rigged)")
    out = []
    it = _progress(todo, progress, desc="examples", unit="mesh")
    for fn, args in it:
        out.append(fn(*args))
    return out


def _progress(seq, enabled: bool, **kw):
    if not enabled:
        return seq
    from tqdm import tqdm

    return tqdm(seq, file=sys.stderr, leave=False, **kw)


# ---------------------------------------------------------------------------------------------------
# the max-margin objective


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


def _optimizer(name: str, lr):
    makers = {"adam": optax.adam, "sgd": optax.sgd, "adamw": optax.adamw}
    if name not in makers:
        raise ConfigError(f"optimizer must be one of {', '.join(makers)}, got {name!r}")
    return makers[name](lr)


@partial(jax.jit, static_argnames=("steps", "optimizer"))
def fit_weights(w0, pool: Pool, hyper: Hyper, lr, steps: int, optimizer: str = "adam"):
    """Minimise :func:`margin_loss` from ``w0`` by ``steps`` projected optax steps (learning rate
    ``lr`` with cosine decay, ``w >= 0`` after every step). Returns ``(w, losses (steps,))``, ``w``
    the best iterate (its loss <= the loss at ``w0``)."""
    sched = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)
    opt = _optimizer(optimizer, sched)
    grad = jax.value_and_grad(lambda w: margin_loss(w, pool, hyper)[0])

    def step(carry, _):
        w, state, best_w, best_l = carry
        l, g = grad(w)
        better = l < best_l
        best_w = jnp.where(better, w, best_w)
        best_l = jnp.where(better, l, best_l)
        upd, state = opt.update(g, state, w)
        w = optax.projections.projection_non_negative(optax.apply_updates(w, upd))
        return (w, state, best_w, best_l), l

    w0 = jnp.asarray(w0, jnp.float64)
    carry = (w0, opt.init(w0), w0, jnp.asarray(jnp.inf))
    (w, _, best_w, best_l), losses = jax.lax.scan(step, carry, None, length=steps)
    l_last = grad(w)[0]
    return jnp.where(l_last < best_l, w, best_w), losses


def structured_loss(graph, good, sites, tau: float, kind: str = "mean", shape: str = "step") -> float:
    """Delta / margin in [0, 1] from the per-joint losses ``l_c`` of ``d_c = |x(sites_c) - x(good_c)|``:
    ``step`` ``l_c = [d_c >= tau]`` (0 for an embedding that counts as correct) or ``ramp``
    ``l_c = min(1, d_c / tau)``; aggregated by ``mean`` (or ``max``) over the reduced joints."""
    d = np.linalg.norm(graph.centres[np.asarray(sites)] - graph.centres[np.asarray(good)], axis=1)
    r = _joint_losses(d, tau, shape)
    if kind == "mean":
        return float(np.mean(r))
    if kind == "max":
        return float(np.max(r))
    raise ConfigError(f"[learn] delta must be mean or max, got {kind!r}")


def loss_augmentation(graph, good, margin: float, tau: float, kind: str = "mean", shape: str = "step"):
    """(C, n) per-joint share of ``Delta`` for placing joint c at sphere s, for the loss-augmented
    beam (``Delta = sum_c augment[c, site_c]`` exactly when ``kind == "mean"``); None for ``max``,
    which does not decompose over joints (the beam's last layer is then only re-ranked)."""
    if kind != "mean":
        return None
    good = np.asarray(good)
    d = np.linalg.norm(graph.centres[None, :, :] - graph.centres[good][:, None, :], axis=2)  # (C, n)
    return margin * _joint_losses(d, tau, shape) / len(good)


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


@dataclass
class LearnResult:
    """What a learner returns.

    Attributes
    ----------
    what : ``"discrete"`` or ``"refine"``. weights : (9,) or (4,) the learned weights.
    initial : the start weights. curve : one dict per iteration (see :func:`learn_discrete`,
    :func:`learn_refine`). examples : names used; excluded : {name: reason}. seconds : wall time.
    extra : learner-specific (discrete: ``pool`` the final working sets, ``loss_initial`` /
    ``loss_final`` on them, ``selected`` iteration).
    """

    what: str
    weights: np.ndarray
    initial: np.ndarray
    curve: list[dict]
    examples: list[str]
    excluded: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def _initial(cfg: dict, section: str, n: int, paper: np.ndarray) -> np.ndarray:
    init = _get(cfg, section, "init", str, "uniform")
    if init == "uniform":
        u = float(_get(cfg, section, "uniform", float, float(np.mean(paper))))
        return np.full(n, u)
    if init == "paper":
        return paper.copy()
    p = Path(init)
    w = penalty_weights(p if p.is_absolute() else Path(cfg.get("_path", ".")).parent / p)
    return np.asarray(w["discrete" if n == 9 else "refine"])


def _pad_pool(phi_good: np.ndarray, sets: list[dict], weight: np.ndarray) -> Pool:
    N = len(sets)
    K = max([len(s) for s in sets] + [1])
    K = 1 << (K - 1).bit_length()
    phi = np.zeros((N, K, 9))
    delta = np.zeros((N, K))
    mask = np.zeros((N, K), bool)
    for n, s in enumerate(sets):
        for k, (p, d) in enumerate(s.values()):
            phi[n, k], delta[n, k], mask[n, k] = p, d, True
    return Pool(*(jnp.asarray(x) for x in (phi_good, phi, delta, mask, np.asarray(weight, float))))


def _oracle(
    ex: Example,
    w: np.ndarray,
    phi_good: np.ndarray,
    margin: float,
    tau: float,
    beam_width: int,
    keep: int,
    kind: str = "mean",
    shape: str = "step",
):
    """The beam's last layer under ``w``, re-ranked by ``Delta - w.(phi - phi*)``.

    Returns (top sites or None, [(violation, sites tuple, delta)] sorted, largest first)."""
    from .search import best_embeddings

    try:
        found = best_embeddings(
            ex.graph, ex.reduced, k=keep, weights=w, beam_width=beam_width,
            augment=loss_augmentation(ex.graph, ex.good, margin, tau, kind, shape),
        )
    except EmbeddingError:
        return None, []
    g = float(w @ phi_good)
    out = []
    for sites, pen in found:
        if np.array_equal(sites, ex.good):
            continue
        d = margin * structured_loss(ex.graph, ex.good, sites, tau, kind, shape)
        if d <= 0:  # counts as correct: not a competitor
            continue
        out.append((d - (pen - g), tuple(int(s) for s in sites), d))
    out.sort(key=lambda t: -t[0])
    return found[0][0], out


def learn_discrete(examples: list[Example], config: dict, progress: bool = False) -> LearnResult:
    """Max-margin discrete weights (see the module docstring) from ``config["learn"]``.

    Keys: ``init`` (uniform | paper | a weights TOML), ``uniform``, ``margin``, ``tau``, ``lam``,
    ``budget_fraction`` (beta), ``budget_weight`` (mu), ``iterations`` (oracle rounds),
    ``inner_steps``, ``learning_rate``, ``optimizer``, ``beam_width``, ``beam_keep`` (runners-up
    re-ranked), ``add_per_iteration`` (violators added per example and round), ``select`` (last |
    best: the iterate with most examples embedded correctly by the oracle, then lowest loss).

    ``curve[t]`` (t = 0..iterations, the oracle run with the weights after t fits): ``loss``,
    ``hinge``, ``budget``, ``reg`` (on the working sets after adding, before the fit),
    ``loss_fit`` (after the fit), ``n_violators`` (examples with a margin violator in the beam),
    ``n_correct`` (top embedding within tau of the good one at every joint), ``n_failed`` (no
    embedding), ``mean_dist``, ``constraints``, ``weights``, ``seconds``.
    """
    from .search import score_embedding

    t0 = time.perf_counter()
    paper = paper_weights()["discrete"]
    w = _initial(config, "learn", 9, paper)
    w_init = w.copy()
    margin = _get(config, "learn", "margin", float)
    tau = _get(config, "learn", "tau", float)
    kind = _get(config, "learn", "delta", str, "mean")
    shape = _get(config, "learn", "delta_shape", str, "step")
    if examples:  # validates kind and shape
        structured_loss(examples[0].graph, examples[0].good, examples[0].good, tau, kind, shape)
    budget = float(stage_params("embedding")["budget"])
    nomatch = float(stage_params("embedding")["nomatch"])
    cap = _get(config, "learn", "slack_cap", float, 0.0)
    hyper = Hyper(
        _get(config, "learn", "lam", float),
        _get(config, "learn", "budget_fraction", float) * budget,
        _get(config, "learn", "budget_weight", float),
        cap * margin if cap > 0 else math.inf,
    )
    iters = _get(config, "learn", "iterations", int)
    steps = _get(config, "learn", "inner_steps", int)
    lr = _get(config, "learn", "learning_rate", float)
    opt = _get(config, "learn", "optimizer", str, "adam")
    bw = _get(config, "learn", "beam_width", int)
    keep = _get(config, "learn", "beam_keep", int)
    add = _get(config, "learn", "add_per_iteration", int)
    select = _get(config, "learn", "select", str, "best")
    if select not in ("best", "last"):
        raise ConfigError(f"{config.get('_path')}: [learn] select must be best or last")
    _optimizer(opt, lr)

    excluded, used, phis = {}, [], []
    for ex in examples:
        _, phi = score_embedding(ex.graph, ex.reduced, ex.good, w)
        if np.any(phi >= 0.1 * nomatch):
            bad = [DISCRETE_NAMES[i] for i in np.flatnonzero(phi >= 0.1 * nomatch)]
            excluded[ex.name] = "good embedding hard-rejected (" + ", ".join(bad) + ")"
            continue
        used.append(ex)
        phis.append(phi)
    if not used:
        raise ConfigError("no usable training example (every good embedding is hard-rejected)")
    phi_good = np.asarray(phis)
    sw = _get(config, "learn", "source_weights", dict, {})
    weight = np.array([float(sw.get(ex.source, 1.0)) for ex in used])
    sets: list[dict] = [dict() for _ in used]
    curve, iterates = [], []
    bar = _progress(range(iters + 1), progress, desc="learn discrete", unit="it")
    for it in bar:
        t_it = time.perf_counter()
        n_viol = n_corr = n_fail = 0
        dists = []
        for n, ex in enumerate(used):
            top, ranked = _oracle(ex, w, phi_good[n], margin, tau, bw, keep, kind, shape)
            if top is None:
                n_fail += 1
            else:
                d = site_distances(ex.graph, ex.good, top)
                dists.append(float(d.mean()))
                n_corr += bool(np.all(d < tau))
            viol = [r for r in ranked if r[0] > 1e-12]
            n_viol += bool(viol)
            added = 0
            for _, sites, dl in viol:
                if added >= add:
                    break
                if sites in sets[n]:
                    continue
                _, phi = score_embedding(ex.graph, ex.reduced, np.asarray(sites), w)
                if np.any(phi >= 0.1 * nomatch):
                    continue
                sets[n][sites] = (phi, dl)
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
            constraints=int(sum(len(s) for s in sets)),
            weights=[float(x) for x in w],
        )
        iterates.append(w.copy())
        if it < iters:
            w_new, _ = fit_weights(jnp.asarray(w), pool, hyper, lr, steps, opt)
            w = np.asarray(w_new)
            row["loss_fit"] = float(margin_loss(jnp.asarray(w), pool, hyper)[0])
        row["seconds"] = time.perf_counter() - t_it
        curve.append(row)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{row['loss']:.4f}", correct=f"{n_corr}/{len(used)}", viol=n_viol)
    pool = _pad_pool(phi_good, sets, weight)
    final_losses = [float(margin_loss(jnp.asarray(x), pool, hyper)[0]) for x in iterates]
    if select == "best":
        order = sorted(range(len(iterates)), key=lambda t: (-curve[t]["n_correct"], final_losses[t]))
        chosen = order[0]
    else:
        chosen = len(iterates) - 1
    extra = dict(
        pool=pool,
        hyper=hyper,
        loss_initial=final_losses[0],
        loss_final=final_losses[chosen],
        pool_losses=final_losses,
        selected=chosen,
        tau=tau,
        margin=margin,
    )
    return LearnResult(
        "discrete",
        iterates[chosen],
        w_init,
        curve,
        [e.name for e in used],
        excluded,
        time.perf_counter() - t0,
        extra,
    )


def evaluate_discrete(examples: list[Example], weights, tau: float, beam_width: int | None = None) -> dict:
    """Embed every example with ``weights`` (9,) (:func:`rigjax.search.discrete_embed`).

    Returns dict: ``n``, ``correct`` (share with every reduced joint within ``tau`` of its good
    sphere), ``mean_dist`` (mean over examples of the mean reduced-joint distance to the good
    spheres, failures excluded), ``failed`` (no embedding), ``joint_error`` (mean full-joint
    distance to the ground truth where there is one), ``rows`` (per example).
    """
    from .search import discrete_embed

    rows = []
    for ex in examples:
        row = dict(name=ex.name, source=ex.source)
        try:
            emb = discrete_embed(ex.graph, ex.reduced, np.asarray(weights, float), beam_width=beam_width)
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
    return _summary(rows)


def _summary(rows: list[dict]) -> dict:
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


# ---------------------------------------------------------------------------------------------------
# refinement weights


def _freeze(d: dict | None):
    return tuple(sorted((d or {}).items()))


@partial(jax.jit, static_argnames=("parents", "symmetric", "params"))
def _refine_loss_grad(theta, joints0, template, field_, medial, gt, mask, parents, symmetric, params):
    from .refine import refine_joints

    def loss(th):
        j, rep = refine_joints(
            joints0, template, parents, symmetric, field_, medial, jnp.exp(th), params=dict(params) or None
        )
        d2 = jnp.sum((j - gt) ** 2, axis=-1)
        return jnp.sum(jnp.where(mask, d2, 0.0)) / jnp.maximum(jnp.sum(mask), 1), (j, rep["result"])

    (value, (j, result)), g = jax.value_and_grad(loss, has_aux=True)(theta)
    return value, g, j, result


def refine_start(ex: Example, discrete_weights=None, beam_width: int | None = None) -> np.ndarray:
    """(J, 3) the discrete embedding's full-skeleton joints (start of refinement), cached."""
    from .search import discrete_embed

    w = paper_weights()["discrete"] if discrete_weights is None else np.asarray(discrete_weights, float)
    key = ("start", id(ex), w.tobytes(), beam_width)

    def make():
        return discrete_embed(ex.graph, ex.reduced, w, beam_width=beam_width).joints

    return _cached(key, make)


def refine_loss(ex: Example, theta, joints0=None, params: dict | None = None):
    """``(loss, grad (4,), refined joints (J, 3), solver result code)`` of one example at log-weights
    ``theta`` (4,): loss = mean over ground-truth joints of the squared distance (normalized units^2)
    after :func:`rigjax.refine.refine_joints`; grad = its gradient (implicit adjoint)."""
    from .refine import pad_medial

    if ex.disc is None or ex.gt_joints is None:
        raise ConfigError(f"{ex.name}: refinement learning needs a discretization and ground truth")
    j0 = refine_start(ex) if joints0 is None else joints0
    sk = ex.skeleton
    med = _cached(("medial", id(ex)), lambda: pad_medial(ex.disc.medial.centres))
    v, g, j, res = _refine_loss_grad(
        jnp.asarray(theta, jnp.float64),
        jnp.asarray(j0, jnp.float64),
        jnp.asarray(sk.scaled_positions, jnp.float64),
        ex.disc.field,
        med,
        jnp.asarray(ex.gt_joints),
        jnp.asarray(ex.gt_mask),
        tuple(sk.parents),
        tuple(sk.symmetric),
        _freeze(params),
    )
    return float(v), np.asarray(g), np.asarray(j), int(res)


def learn_refine(examples: list[Example], config: dict, progress: bool = False) -> LearnResult:
    """Refinement weights (4,) by gradient descent on log-weights (see the module docstring).

    ``config["learn"]`` keys: ``init`` (paper | uniform | a weights TOML), ``iterations``,
    ``learning_rate``, ``optimizer``, ``fix_scale`` (keep the mean log-weight), ``select`` (best |
    last), optional ``[refine_params]`` (``[refine]`` stage overrides). Every example starts from
    its discrete embedding with the paper's weights. ``curve[t]``: ``loss`` (mean squared joint
    error, normalized units^2), ``rmse``, ``grad_norm``, ``n_unconverged`` (last solve not
    successful), ``weights``, ``seconds``.
    """
    t0 = time.perf_counter()
    paper = paper_weights()["refine"]
    w0 = _initial(config, "learn", 4, paper)
    theta = np.log(w0)
    anchor = float(np.mean(np.log(paper)))
    fix = bool(_get(config, "learn", "fix_scale", bool, True))
    if fix:
        theta = theta - theta.mean() + anchor
    iters = _get(config, "learn", "iterations", int)
    lr = _get(config, "learn", "learning_rate", float)
    opt = _optimizer(_get(config, "learn", "optimizer", str, "adam"), lr)
    select = _get(config, "learn", "select", str, "best")
    params = config.get("refine_params") or None
    used, excluded = [], {}
    for ex in examples:
        if ex.disc is None or ex.gt_joints is None:
            excluded[ex.name] = "no discretization or ground truth"
        else:
            used.append(ex)
    if not used:
        raise ConfigError("no usable refinement example (need a discretization and ground truth)")
    state = opt.init(jnp.asarray(theta))
    curve, thetas = [], []
    bar = _progress(range(iters + 1), progress, desc="learn refine", unit="it")
    for it in bar:
        t_it = time.perf_counter()
        vals, grads, bad = [], [], 0
        for ex in used:
            v, g, _, res = refine_loss(ex, theta, params=params)
            vals.append(v)
            grads.append(g)
            bad += res != 0
        loss = float(np.mean(vals))
        g = np.mean(grads, axis=0)
        curve.append(
            dict(
                iteration=it,
                loss=loss,
                rmse=math.sqrt(loss),
                grad_norm=float(np.linalg.norm(g)),
                n_unconverged=int(bad),
                weights=[float(x) for x in np.exp(theta)],
            )
        )
        thetas.append(theta.copy())
        if it < iters:
            upd, state = opt.update(jnp.asarray(g), state, jnp.asarray(theta))
            theta = np.asarray(optax.apply_updates(jnp.asarray(theta), upd))
            if fix:
                theta = theta - theta.mean() + anchor
        curve[-1]["seconds"] = time.perf_counter() - t_it
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(rmse=f"{math.sqrt(loss):.4f}")
    chosen = int(np.argmin([c["loss"] for c in curve])) if select == "best" else len(curve) - 1
    return LearnResult(
        "refine",
        np.exp(thetas[chosen]),
        w0,
        curve,
        [e.name for e in used],
        excluded,
        time.perf_counter() - t0,
        dict(selected=chosen),
    )


def evaluate_refine(examples: list[Example], weights, params: dict | None = None) -> dict:
    """Refine every example (from its paper-weight discrete embedding) with ``weights`` (4,).

    Returns dict: ``n``, ``rmse`` (root mean squared joint error over all examples, normalized units),
    ``mean_error`` (mean joint distance), ``start_error`` (the same before refinement), ``rows``."""
    theta = np.log(np.asarray(weights, float))
    rows = []
    for ex in examples:
        if ex.disc is None or ex.gt_joints is None:
            continue
        try:
            v, _, j, res = refine_loss(ex, theta, params=params)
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
                mse=v,
                result=res,
                mean_error=float(np.linalg.norm(j[m] - ex.gt_joints[m], axis=1).mean()),
                start_error=float(np.linalg.norm(j0[m] - ex.gt_joints[m], axis=1).mean()),
            )
        )
    ok = [r for r in rows if not r["failed"]]
    return dict(
        n=len(rows),
        failed=len(rows) - len(ok),
        rmse=math.sqrt(np.mean([r["mse"] for r in ok])) if ok else math.nan,
        mean_error=float(np.mean([r["mean_error"] for r in ok])) if ok else math.nan,
        start_error=float(np.mean([r["start_error"] for r in ok])) if ok else math.nan,
        rows=rows,
    )


# ---------------------------------------------------------------------------------------------------
# the weights TOML and the CLI core


def _fmt_list(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def weights_toml(discrete, refine, comment: str = "") -> str:
    """A penalty-weights TOML (``[discrete]`` and ``[refine]`` ``names`` and ``weights``), readable by
    :func:`rigjax._config.penalty_weights` and ``rigjax rig --config``."""
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    names9 = ", ".join(f'"{n}"' for n in DISCRETE_NAMES)
    names4 = ", ".join(f'"{n}"' for n in REFINE_NAMES)
    return (
        f"{head}\n[discrete]\nnames = [{names9}]\nweights = {_fmt_list(discrete)}\n\n"
        f"[refine]\nnames = [{names4}]\nweights = {_fmt_list(refine)}\n"
    )


def _write(path: str | Path, text: str) -> None:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as e:
        raise ConfigError(f"{path}: cannot write ({e.strerror})") from None


def format_curve(result: LearnResult) -> str:
    """The learning curve as a text table (one line per iteration)."""
    if result.what == "discrete":
        lines = ["  it     loss    hinge   budget  violators  correct  constraints  mean_dist"]
        for r in result.curve:
            lines.append(
                f"{r['iteration']:4d} {r['loss']:8.4f} {r['hinge']:8.4f} {r['budget']:8.4f} "
                f"{r['n_violators']:6d}/{r['n_examples']:<3d} {r['n_correct']:4d}/{r['n_examples']:<3d} "
                f"{r['constraints']:8d}    {r['mean_dist']:8.4f}"
            )
    else:
        lines = ["  it        loss      rmse   grad_norm  unconverged  weights"]
        for r in result.curve:
            w = " ".join(f"{x:.4g}" for x in r["weights"])
            lines.append(
                f"{r['iteration']:4d} {r['loss']:11.4e} {r['rmse']:9.5f} {r['grad_norm']:11.3e}"
                f" {r['n_unconverged']:8d}     {w}"
            )
    return "\n".join(lines)


def format_comparison(table: dict[str, dict], what: str) -> str:
    """Rows ``{label: evaluation dict}`` as a text table."""
    if what == "discrete":
        lines = [
            f"{'weights':10s} {'n':>4s} {'correct':>8s} {'failed':>6s} {'mean_dist':>10s} {'joint_err':>10s}"
        ]
        for k, e in table.items():
            lines.append(
                f"{k:10s} {e['n']:4d} {e['correct']:8.2%} {e['failed']:6d} {e['mean_dist']:10.4f} "
                f"{e['joint_error']:10.4f}"
            )
    else:
        lines = [f"{'weights':10s} {'n':>4s} {'rmse':>9s} {'mean_err':>9s} {'start_err':>9s}"]
        for k, e in table.items():
            lines.append(
                f"{k:10s} {e['n']:4d} {e['rmse']:9.5f} {e['mean_error']:9.5f} {e['start_error']:9.5f}"
            )
    return "\n".join(lines)


def compare(what: str, examples: list[Example], weights: dict[str, np.ndarray], config: dict) -> dict:
    """``{label: evaluation}`` of several weight vectors on ``examples`` (dev)."""
    out = {}
    for label, w in weights.items():
        if what == "discrete":
            out[label] = evaluate_discrete(
                examples, w, _get(config, "learn", "tau", float), config.get("eval", {}).get("beam_width")
            )
        else:
            out[label] = evaluate_refine(examples, w, config.get("refine_params") or None)
    return out


def run_learn(
    what: str,
    config: str | Path,
    out: str | Path | None = None,
    *,
    variant: str | None = None,
    overrides: dict | None = None,
    progress: bool = True,
) -> LearnResult:
    """``rigjax learn discrete|refine``: learn, write the weights TOML, report on stderr.

    Parameters
    ----------
    what : ``"discrete"`` or ``"refine"``. config : a ``configs/learn/*.toml``. out : the weights
        TOML to write (the other section is the paper's); None prints it on stdout.
    variant : a section of the config merged over it (``"small"``). overrides : nested dict merged
        last. progress : tqdm bars and the tables on stderr.

    Returns the :class:`LearnResult`; ``extra["comparison"]`` holds the dev evaluation
    (``[eval] enabled``): uniform / paper / learned (discrete) or paper / learned (refine).
    """
    if what not in ("discrete", "refine"):
        raise ConfigError(f"learn: what must be 'discrete' or 'refine', got {what!r}")
    cfg = load_config(config, variant, overrides)
    data = cfg.get("data")
    if not isinstance(data, dict):
        raise ConfigError(f"{config}: no [data] table")
    examples = build_examples(data, progress)
    learner = learn_discrete if what == "discrete" else learn_refine
    res = learner(examples, cfg, progress=progress)
    paper = paper_weights()
    log = sys.stderr if progress else None
    if log:
        print(f"learn {what}: {len(res.examples)} examples, {res.seconds:.1f} s", file=log)
        for k, v in res.excluded.items():
            print(f"  excluded {k}: {v}", file=log)
        print(format_curve(res), file=log)
    ev = cfg.get("eval", {})
    if ev.get("enabled", True):
        extra = build_examples(_merge(data, ev.get("data", {})), progress) if ev.get("data") else []
        names = {e.name for e in examples}
        evs = examples + [e for e in extra if e.name not in names]
        if what == "discrete":
            table = {
                "uniform": np.full(
                    9, float(_get(cfg, "learn", "uniform", float, float(np.mean(paper["discrete"]))))
                ),
                "paper": paper["discrete"],
                "learned": res.weights,
            }
        else:
            table = {"paper": paper["refine"], "learned": res.weights}
        res.extra["comparison"] = compare(what, evs, table, cfg)
        if log:
            print(f"dev evaluation ({len(evs)} examples):", file=log)
            print(format_comparison(res.extra["comparison"], what), file=log)
    disc = res.weights if what == "discrete" else paper["discrete"]
    ref = res.weights if what == "refine" else paper["refine"]
    last = res.curve[res.extra.get("selected", -1)]
    comment = (
        f"rigjax learn {what} --config {config}{f' (variant {variant})' if variant else ''}\n"
        f"{len(res.examples)} dev examples, iteration {res.extra.get('selected')} selected, "
        f"loss {last['loss']:.6g}; the other section is the paper's (pinocchio2007.toml)"
    )
    text = weights_toml(disc, ref, comment)
    if out is None:
        sys.stdout.write(text)
    else:
        _write(out, text)
        if log:
            print(f"wrote {out}", file=log)
    return res
