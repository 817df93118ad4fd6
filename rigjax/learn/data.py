"""Learning examples: a sphere graph, a reduced skeleton and its good embedding.

Sources: ``procedural`` characters (:mod:`rigjax.procedural`, exact ground truth), the original
program's dev embeddings (``reference``: ``X_discrete.txt`` of ``<shared>/reference/pinocchio``)
and rigged dev models (``rigged``: ground truth through the correspondence configs). The dev split
only (``configs/splits.toml``): a test name is a ConfigError. Units: normalized (the mesh's
longest side 0.9).

Examples are cached by value (kind, seed, variation / name, data root) in small LRU caches, so
learners and evaluations in one process share discretizations; :func:`clear_cache` drops them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .._config import splits
from .._x64 import float64
from ..errors import ConfigError
from ..evaluate import load_ground_truth, rigged_corpus, shared_root
from ..graph import graph_from_edges
from ..mesh import load_mesh, mesh_from_arrays
from ..procedural import make_biped, make_quadruped
from ..search import candidate_sites
from ..skeleton import load_skeleton, reduce_skeleton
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


@lru_cache(maxsize=CACHE_SIZE)
def _rigged(name: str, corpus: str) -> Example:
    gt = load_ground_truth(name, corpus)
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
    R = gt.input_rotation
    if R is not None:  # face the template's +z: rotate about the box centre, renormalize
        c = 0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0))
        mesh = mesh_from_arrays((mesh.vertices - c) @ R.T + c, mesh.faces, source=str(gt.mesh_path))
        J = mesh.to_normalized((J - c) @ R.T + c)
    if not mask[list(red.c_to_f)].all():
        raise ConfigError(f"rigged {name!r}: a reduced joint has no ground-truth correspondence")
    key = ("rigged", name, corpus)
    return _make(name, "rigged", key, gt.template, discretize(mesh), J, mask, info={"rotated": R is not None})


@float64
def rigged_example(name: str, shared: str | Path | None = None) -> Example:
    """A rigged dev model (:func:`rigjax.evaluate.load_ground_truth`): its template joints through
    the correspondence; a model with an ``[input_rotation]`` is rotated to face +z first.
    ``shared``: the shared data root (default ``$RIGJAX_SHARED``)."""
    _dev("rigged", [name])
    return _rigged(name, str(rigged_corpus(shared)))


@float64
def build_examples(data: dict, progress: bool = False, shared: str | Path | None = None) -> list[Example]:
    """Examples from a ``[data]``-like table: ``sources`` (procedural, reference, rigged),
    ``biped_seeds``, ``quadruped_seeds``, ``variation``, ``reference`` (names; empty = every dev
    reference), ``reference_graph``, ``rigged`` (dev model names). ``shared``: the shared data
    root for reference and rigged examples (default ``$RIGJAX_SHARED``)."""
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
            todo += [(rigged_example, (n, shared)) for n in data.get("rigged", [])]
        else:
            raise ConfigError(f"unknown data source {s!r} (procedural, reference, rigged)")
    return [fn(*args) for fn, args in progress_bar(todo, progress, desc="examples", unit="mesh")]


def clear_examples() -> None:
    """Forget the cached examples (discretizations)."""
    for fn in (_procedural, _reference, _rigged, _skeleton):
        fn.cache_clear()
