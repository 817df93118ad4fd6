"""Learning examples: a sphere graph, a reduced skeleton and its good embedding.

Sources: ``procedural`` characters (:mod:`rigjax.procedural`, exact ground truth), the original
program's dev embeddings (``reference``: ``X_discrete.txt`` of ``<shared>/reference/pinocchio``)
and dev artist rigs (``rigged``: ``rigged/`` dev models and ``rigged_more/``, the artist skeleton
mapped onto the template through the correspondence configs; :func:`rigged_example` says how). The dev split
only (``configs/splits.toml``): a test name is a ConfigError. Units: normalized (the mesh's
longest side 0.9).

Examples are cached by value (kind, seed, variation / name, data root) in small LRU caches, so
learners and evaluations in one process share discretizations; :func:`clear_cache` drops them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from .._config import splits
from .._x64 import float64
from ..batch import run_tasks
from ..errors import ConfigError
from ..evaluate import (
    correspondence_config,
    end_errors,
    load_ground_truth,
    rigged_corpus,
    shared_root,
    split_models,
)
from ..graph import graph_from_edges
from ..mesh import load_mesh, mesh_from_arrays
from ..params import default_options
from ..procedural import make_biped, make_quadruped
from ..search import candidate_sites, score_embedding
from ..skeleton import Skeleton, load_skeleton, reduce_skeleton
from ..spheres import discretize
from ._common import progress as progress_bar

#: Examples kept per source (a discretization is a few MB).
CACHE_SIZE = 64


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
    key : hashable value identity (how the example was made) for caches of derived data
        (e.g. refinement starts); None: not cached.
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
    key: tuple | None = None


@lru_cache(maxsize=16)
def _skeleton(name: str):
    s = load_skeleton(name)
    return s, reduce_skeleton(s)


def _snap(graph, reduced, target: np.ndarray) -> np.ndarray:
    """(C,) the candidate sphere of each reduced joint nearest to ``target`` (C, 3)."""
    cands = candidate_sites(graph, reduced)
    X = graph.centres
    return np.array([int(c[np.argmin(np.linalg.norm(X[c] - t, axis=1))]) for c, t in zip(cands, target)])


def _make(name, source, key, skel_name, disc, gt_full=None, mask=None, target=None, graph=None, info=None):
    skel, red = _skeleton(skel_name)
    graph = disc.graph if graph is None else graph
    if target is None:
        target = np.asarray(gt_full)[list(red.c_to_f)]
    good = _snap(graph, red, target)
    return Example(
        name, source, skel, red, graph, good, np.asarray(target, float), gt_full, mask, disc, info or {}, key
    )


def _dev(kind: str, names: list[str]) -> list[str]:
    dev = splits().get("dev", {}).get(kind, [])
    test = splits().get("test", {}).get(kind, [])
    for n in names:
        if n in test or n not in dev:
            raise ConfigError(
                f"{n!r} is not a dev {kind} name (configs/splits.toml): never learn on test data"
            )
    return list(names)


@lru_cache(maxsize=CACHE_SIZE)
def _procedural(kind: str, seed: int, variation: float | None) -> Example:
    maker = {"biped": make_biped, "quadruped": make_quadruped}[kind]
    ch = maker(seed=seed, variation=variation)
    mesh = ch.to_mesh()
    gt = ch.normalized_joints(mesh)
    key = ("procedural", kind, seed, variation)
    disc = discretize(mesh)
    return _make(f"{kind}-{seed}", "procedural", key, ch.skeleton, disc, gt, np.ones(len(gt), bool))


@float64
def procedural_example(kind: str, seed: int, variation: float | None = None) -> Example:
    """A procedural ``biped`` / ``quadruped`` (:mod:`rigjax.procedural`) with its ground truth."""
    if kind not in ("biped", "quadruped"):
        raise ConfigError(f"procedural kind must be biped or quadruped, got {kind!r}")
    return _procedural(kind, int(seed), None if variation is None else float(variation))


@lru_cache(maxsize=CACHE_SIZE)
def _reference(name: str, graph_kind: str, root: str) -> Example:
    ref = Path(root) / "reference" / "pinocchio"
    key = ("reference", name, graph_kind, root)
    try:
        S = np.loadtxt(ref / f"{name}_spheres.txt", ndmin=2)
        sites = {}
        with open(ref / f"{name}_discrete.txt") as f:
            for line in f:
                t = line.split()
                if t and t[0] == "c":
                    sites[int(t[1])] = int(t[2])
        E = None
        if graph_kind == "original":
            E = np.loadtxt(ref / f"{name}_graph_edges.txt", dtype=np.int64, ndmin=2)
    except OSError as e:
        raise ConfigError(f"reference {name!r}: cannot read {ref} ({e.strerror})") from None
    target = S[[sites[c] for c in sorted(sites)], :3]
    if graph_kind == "original":
        g = graph_from_edges(S[:, :3], S[:, 3], E)
        return _make(name, "reference", key, "human", None, target=target, graph=g)
    meshes = [m for m in splits()["dev"]["meshes"] if Path(m).stem == name]
    if not meshes:
        raise ConfigError(f"reference {name!r}: no dev mesh of that name in configs/splits.toml")
    disc = discretize(load_mesh(Path(root) / "corpus" / meshes[0]))
    return _make(name, "reference", key, "human", disc, target=target)


@float64
def reference_example(name: str, graph_kind: str = "ours", shared: str | Path | None = None) -> Example:
    """The original's dev embedding ``X_discrete.txt`` as the good embedding (human skeleton).

    ``graph_kind``: ``"ours"`` (discretize the mesh, map the original's spheres to our nearest
    candidate) or ``"original"`` (its own spheres and graph edges; no refinement data).
    ``shared``: the shared data root (default ``$RIGJAX_SHARED``).
    """
    _dev("reference", [name])
    if graph_kind not in ("ours", "original"):
        raise ConfigError(f"reference_graph must be 'ours' or 'original', got {graph_kind!r}")
    return _reference(name, graph_kind, str(shared_root(shared)))


#: Asset-source prefixes that name a family (a publisher's style: same skeleton conventions, same modelling).
FAMILY_PREFIXES = ("quaternius", "kaykit", "gdquest", "godot")


def family(name: str) -> str:
    """The asset family of a rigged model: its source prefix (``quaternius_wolf`` -> ``quaternius``), else
    the model itself (``cesium_man``). Leave-one-family-out folds never split a family."""
    head = name.split("_", 1)[0]
    return head if head in FAMILY_PREFIXES else name


def _rigged_corpus_name(name: str) -> str:
    """The corpus of a dev artist rig, from its correspondence config; ConfigError for anything that is
    not dev (the test models of ``rigged/``, ``rigged_test/``, models without a template)."""
    try:
        cfg = correspondence_config(name)
    except ConfigError:
        cfg = {}
    corpus = str(cfg.get("corpus", "rigged"))
    if corpus == "rigged":
        _dev("rigged", [name])
    elif corpus != "rigged_more":
        raise ConfigError(
            f"{name!r} is in corpus {corpus!r}, not dev (configs/splits.toml): never learn on test data"
        )
    if not cfg.get("template"):
        raise ConfigError(f"rigged {name!r}: no correspondence config with a template")
    return corpus


def dev_rigged_models() -> list[str]:
    """Every dev artist rig with a template: the dev models of ``rigged/`` (``configs/splits.toml``) and
    every hand-mapped model of the dev corpora (``rigged_more``), sorted
    (:func:`rigjax.evaluate.split_models` ``("dev", templated=True)``)."""
    return split_models("dev", templated=True)


def _subtree_skin_centroid(gt, gname: str) -> np.ndarray | None:
    """(3,) input coordinates: the centroid of the vertices whose dominant skin weight is on ``gname`` or a
    joint below it (compared joints), None when that subtree carries no vertex."""
    names = list(gt.names)
    if gname not in names:
        return None
    members = {names.index(gname)}
    grew = True
    while grew:
        kids = {k for k, p in enumerate(gt.parents) if p in members} - members
        members |= kids
        grew = bool(kids)
    W = gt.weights
    carried = W.max(axis=1) > 0
    dom = np.argmax(W, axis=1)
    sel = carried & np.isin(dom, sorted(members))
    return gt.vertices[sel].mean(axis=0) if sel.any() else None


#: Label modes of artist rigs (see :func:`rigged_example`).
LABELS = ("nearest", "completed")
#: ``completed`` labels: an inner joint within this of its artist target (normalized units), among its
#: INNER_KEEP nearest candidates.
INNER_RADIUS = 0.15
INNER_KEEP = 8


def _complete(graph, skel, red, target: np.ndarray, nearest: np.ndarray) -> tuple[np.ndarray, str]:
    """The ``completed`` label: the ends at their nearest candidate spheres (as ``nearest``), each inner
    reduced joint at the candidate sphere within INNER_RADIUS of its target (at most INNER_KEEP nearest)
    that gives the lowest uniform-weight penalty, by enumeration (the label stays in the search's own
    candidate sets); the nearest label when no combination is free of hard rejections."""
    leaf = [f not in list(skel.parents) for f in red.c_to_f]
    cands = candidate_sites(graph, red)
    X = graph.centres
    choices = []
    for c, cs in enumerate(cands):
        if leaf[c]:
            choices.append([int(nearest[c])])
            continue
        d = np.linalg.norm(X[cs] - target[c], axis=1)
        keep = cs[np.argsort(d)[:INNER_KEEP]]
        keep = keep[np.linalg.norm(X[keep] - target[c], axis=1) <= INNER_RADIUS]
        choices.append([int(x) for x in keep] or [int(nearest[c])])
    w = np.full(9, float(np.mean(default_options().weights.discrete)))
    best, best_pen = None, np.inf
    for sites in product(*choices):
        pen, phi = score_embedding(graph, red, np.asarray(sites), w)
        if np.all(phi < 0.1 * default_options().embedding.nomatch) and pen < best_pen:
            best, best_pen = np.asarray(sites, np.int64), pen
    if best is None:
        return nearest, "nearest (every completion hard-rejected)"
    return best, "completed"


@lru_cache(maxsize=CACHE_SIZE)
def _rigged(name: str, corpus: str, label: str = "nearest") -> Example:
    gt = load_ground_truth(name, corpus)
    skel, red = _skeleton(gt.template)
    m = load_mesh(gt.mesh_path)
    R = gt.input_rotation
    # The pipeline's frame (rigjax.rig(..., rotate=R) as benchmarks/bench_real.py): the input vertices
    # rotated, then normalized again; joints and skin follow the same map.
    work = m if R is None else mesh_from_arrays(m.input_vertices @ R.T, m.faces, source=str(gt.mesh_path))
    Rm = np.eye(3) if R is None else np.asarray(R, float)

    def to_norm(P):
        return work.to_normalized(np.asarray(P, float) @ Rm.T)

    pos = {n: p for n, p in zip(gt.all_names, gt.all_joints)}
    J = np.zeros((skel.n_joints, 3))
    mask = np.zeros(skel.n_joints, bool)
    mapped: dict[int, str] = {}
    for i, jn in enumerate(skel.names):
        g = gt.correspondence.get(jn)
        if g is not None and g in pos:
            J[i], mask[i], mapped[i] = to_norm(pos[g]), True, g
    target = np.zeros((red.n_joints, 3))
    conv = {}
    for c, f in enumerate(red.c_to_f):
        is_leaf = f not in list(skel.parents)
        a = f if f in mapped or not is_leaf else int(skel.parents[f])  # an end without a toe joint: the ankle
        if a not in mapped:
            raise ConfigError(f"rigged {name!r}: reduced joint {skel.names[f]!r} has no ground-truth joint")
        if not is_leaf:
            target[c] = J[f]
            continue
        cen = _subtree_skin_centroid(gt, mapped[a])
        target[c] = J[a] if cen is None else to_norm(cen)
        conv[skel.names[f]] = ("skin centroid of " if cen is not None else "") + mapped[a]
    key = ("rigged", name, corpus, label)
    info = {"rotated": R is not None, "family": family(name), "gt": gt, "mesh": work,
            "rotation": R, "end_targets": conv}  # fmt: skip
    ex = _make(name, "rigged", key, gt.template, discretize(work), J, mask, target=target, info=info)
    info["nearest"] = ex.good
    info["label"] = "nearest"
    if label == "completed":
        good, info["label"] = _complete(ex.graph, skel, red, target, ex.good)
        ex = replace(ex, good=good)
    return ex


@float64
def rigged_example(name: str, shared: str | Path | None = None, label: str = "nearest") -> Example:
    """A dev artist rig as a learning example (:func:`rigjax.evaluate.load_ground_truth`).

    Dev only: the dev models of ``rigged/`` (``configs/splits.toml``) and the models of ``rigged_more/``
    (``corpus = "rigged_more"`` in their correspondence, with a template); anything else (``rigged_test/``,
    the test models of ``rigged/``) is a ConfigError. ``shared``: the shared data root (default
    ``$RIGJAX_SHARED``).

    The character is put in the pipeline's frame (the correspondence's ``[input_rotation]``, then the same
    normalisation as :func:`rigjax.rig`; normalized units). Its artist skeleton is mapped onto the template
    through ``configs/correspondence/<name>.toml``:

    * refinement target ``gt_joints`` (J, 3): each mapped template joint at its artist joint;
      ``gt_mask`` is False for unmapped ones (a rig without toe joints has no ``lfoot``), which no loss
      sees.
    * discrete label ``good`` (C,): for each reduced joint, the candidate sphere nearest ``target`` (C, 3).
      Inner reduced joints (``hips``, ``shoulders``) target their artist joint. Artists put the ends at
      a different place than the template: the head joint at the skull base (the template's head is a
      fat joint near the head's centre), the hand joint at the wrist and the foot at the ankle or ball
      (the template's are leaves at the extremity spheres). So an end targets the centroid of the skin
      its artist joint's subtree carries (dominant weight: the head's, hand's, foot's or tail's middle);
      an end without an artist joint (no toe joint) uses its nearest mapped ancestor's (the ankle:
      the whole foot). ``info["end_targets"]`` says what each end targeted.
    * ``label = "completed"``: artists also put the inner joints where the template does not (a
      quadruped's hips and shoulders at spine joints a sixth of its size from the torso's fattest
      spheres, where the template's fat joints go), and the nearest-sphere label then costs more
      under any non-negative weights than the search's own answer in every basis but ``foot``
      (measured on quaternius_horse, cesium_man): nothing to learn from. The completed label keeps
      the ends at their nearest candidate spheres and puts each inner joint at the candidate within
      INNER_RADIUS of its artist joint with the lowest uniform-weight penalty (enumerated; no paper
      weights involved; the label stays in the search's candidate sets); ``info["nearest"]``
      keeps the nearest-sphere label, ``info["label"]`` says which one ``good`` is.

    ``info`` also holds ``family`` (:func:`family`), ``gt`` (the GroundTruth), ``mesh`` (the normalized
    mesh in the pipeline's frame) and ``rotation`` (for end checks in the mesh's own frame).
    """
    corpus = _rigged_corpus_name(name)
    if label not in LABELS:
        raise ConfigError(f"rigged label must be one of {', '.join(LABELS)}, got {label!r}")
    return _rigged(name, str(rigged_corpus(shared, name=corpus)), label)


@float64
def _example_task(task) -> Example:
    """One example (a picklable task ``(function name, args)`` for :func:`rigjax.batch.run_tasks`)."""
    name, args = task
    return _MAKERS[name](*args)


def build_examples(data: dict, progress: bool = False, shared: str | Path | None = None, *,
                   jobs: int | None = 1, scheduler=None) -> list[Example]:
    """Examples from a ``[data]``-like table: ``sources`` (procedural, reference, rigged),
    ``biped_seeds``, ``quadruped_seeds``, ``variation``, ``reference`` (names; empty = every dev
    reference), ``reference_graph``, ``rigged`` (dev artist rig names, or ``"dev"``: every one of
    :func:`dev_rigged_models`), ``rigged_label`` (``nearest`` | ``completed``, see
    :func:`rigged_example`). ``shared``: the shared data
    root for reference and rigged examples (default ``$RIGJAX_SHARED``). ``jobs`` / ``scheduler``:
    build the examples on worker processes or a Dask cluster (:func:`rigjax.batch.run_tasks`;
    default 1: here, in order, with the in-process example cache). The order is kept; an example
    that fails on a worker raises ConfigError naming it."""
    todo = []
    for s in data.get("sources", ["procedural"]):
        if s == "procedural":
            var = data.get("variation")
            todo += [(procedural_example, ("biped", k, var)) for k in data.get("biped_seeds", [])]
            todo += [(procedural_example, ("quadruped", k, var)) for k in data.get("quadruped_seeds", [])]
        elif s == "reference":
            names = data.get("reference") or splits()["dev"]["reference"]
            todo += [(reference_example, (n, data.get("reference_graph", "ours"), shared)) for n in names]
        elif s == "rigged":
            names = data.get("rigged", [])
            names = dev_rigged_models() if names == "dev" else names
            todo += [(rigged_example, (n, shared, data.get("rigged_label", "nearest"))) for n in names]
        else:
            raise ConfigError(f"unknown data source {s!r} (procedural, reference, rigged)")
    if scheduler is None and ((jobs is not None and int(jobs) <= 1) or len(todo) <= 1):
        return [fn(*args) for fn, args in progress_bar(todo, progress, desc="examples", unit="mesh")]
    tasks = [(fn.__name__, args) for fn, args in todo]
    out: list[Any] = [None] * len(tasks)
    bar = progress_bar(range(len(tasks)), progress, desc="examples", unit="mesh")
    results = run_tasks(_example_task, tasks, jobs=jobs, scheduler=scheduler)
    for (i, res), _ in zip(results, bar):
        if not isinstance(res, Example):
            why = getattr(res, "message", res)
            raise ConfigError(f"learn: example {tasks[i][0]}{tasks[i][1][:2]} failed: {why}")
        out[i] = res
    return out


_MAKERS = {f.__name__: f for f in (procedural_example, reference_example, rigged_example)}


def clear_examples() -> None:
    """Forget the cached examples (discretizations)."""
    for fn in (_procedural, _reference, _rigged, _skeleton):
        fn.cache_clear()


def dev_ground_truth(model: str, shared: Path):
    """The ground truth of a dev artist rig (ConfigError for anything that is not dev)."""
    corpus = _rigged_corpus_name(model)  # ConfigError for anything that is not dev
    return load_ground_truth(model, shared / "corpus" / corpus)


def is_right_rig(joints: np.ndarray, skeleton: Skeleton, gt, tolerance: float) -> bool:
    """Every end joint within ``tolerance`` % of L of the artist's (:func:`rigjax.evaluate.end_errors`)."""
    ends = end_errors(joints, skeleton.names, gt, gt.template)
    return bool(ends) and max(ends.values()) <= tolerance
