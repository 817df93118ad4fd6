"""``rigjax learn placement``: learn where artists put each joint from the dev artist rigs.

1. Every dev artist rig (:func:`rigjax.learn.data.dev_rigged_models`: the dev models of ``rigged/`` and
   ``rigged_more/`` with a correspondence) is rigged with its template, upright as its correspondence
   says, with the placement off (:func:`unplaced_rig`; cached as one JSON per model).
2. Each becomes a :class:`PlacementCase`: its refined joints, their placement basis, the artist's joint
   mapped to each template joint, every compared artist joint, the size ``L``, and whether the rig is
   right (:func:`rigjax.evaluate.end_errors` within ``tolerance``).
3. :func:`learn_placement` fits one table per template on the right cases
   (:func:`rigjax.placement.fit_placement`); :func:`validate` measures it on held-out folds.

How conventions that differ between artists are handled: the target is the artist's own joint through
the correspondence (skull base, wrist, ankle, as each artist put it) and the loss also holds every
compared artist joint (CD-J2J), so the table learns the conventions the dev artists share on average;
wrong rigs are left out (their joints say nothing about placement).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._x64 import float64
from ..batch import run_tasks
from ..errors import ConfigError, RigError
from ..evaluate import shared_root
from ..metrics import cd_j2j
from ..params import options_from_dict
from ..pipeline import rig
from ..placement import (
    BASIS_NAMES,
    PlacementExample,
    apply_placement,
    fit_placement,
    placement_basis,
    placement_table,
    side_signs,
)
from ..skeleton import Skeleton, load_skeleton
from ._common import progress as progress_bar
from .data import _rigged_corpus_name, dev_ground_truth, dev_rigged_models, family, is_right_rig
from .proportions import RestSettings, build_rest_cases, learn_rest, rest_positions

__all__ = ["PlacementSettings", "PlacementCase", "mapped_artist_joints", "unplaced_rig", "build_cases",
           "learn_placement", "validate", "write_tables", "placement_settings", "run_learn_placement"]


@dataclass(frozen=True)
class PlacementSettings:
    """``ridge``: weight of ``||c||^2``; ``mapped_weight``: weight of the mapped-joint distance next to
    CD-J2J; ``tolerance``: % of L within which every end joint must lie for a rig to be learned from."""

    ridge: float = 0.1
    mapped_weight: float = 0.0
    tolerance: float = 10.0
    max_steps: int = 500


@float64
def unplaced_rig(model: str, shared: str | Path | None = None, tables: dict[str, str] | None = None
                 ) -> dict[str, Any]:
    """One dev artist model rigged with its template and upright frame, the placement off.

    ``tables``: template name -> a table whose learned rest pose the refinement uses (``[placement]
    rest_pose``); None: the default configuration's rest pose setting.

    Returns a JSON-able row: ``model``, ``template``, ``joints`` (J, 3) in the ground truth's frame,
    ``depth`` (J,) inside the mesh (input units), ``rotation`` (3, 3) (the template's axes in that
    frame, as rows), ``seconds``; or ``error`` (one line) when the model does not rig.
    """
    root = shared_root(shared, dev_fallback=True)
    gt = dev_ground_truth(model, root)
    R = np.eye(3) if gt.input_rotation is None else gt.input_rotation
    place: dict[str, Any] = {"enabled": False}
    if tables is not None:
        place.update(rest_pose=True, tables=dict(tables))
    opts = options_from_dict({"placement": place})
    t0 = time.perf_counter()
    try:
        r = rig(gt.mesh_path, gt.template, config=opts, rotate=R)
        row = dict(model=model, template=gt.template, joints=np.asarray(r.joints).tolist(),
                   depth=list(r.report["placement"]["depth"]),
                   rotation=np.asarray(r.report.get("rotation", np.eye(3))).tolist())
    except RigError as e:
        row = dict(model=model, template=gt.template, error=str(e).splitlines()[0])
    row["seconds"] = time.perf_counter() - t0
    return row


@dataclass(frozen=True)
class PlacementCase:
    """A dev artist rig ready to learn placement from (see the module docstring)."""

    model: str
    skeleton: Skeleton
    example: PlacementExample
    right: bool
    gt: Any

    @property
    def family(self) -> str:
        return family(self.model)

    def placed(self, coefficients: np.ndarray) -> np.ndarray:
        """(J, 3) the joints placed with ``coefficients`` (no keep-inside step: no field here)."""
        return np.asarray(apply_placement(self.example.joints, self.example.basis, coefficients))

    def scores(self, joints: np.ndarray, tolerance: float) -> dict[str, Any]:
        """CD-J2J, the mean mapped-joint distance (% of L) and "right" of ``joints``."""
        ex = self.example
        ok = np.all(np.isfinite(ex.artist), axis=1)
        mapped = 100.0 * np.linalg.norm(joints[ok] - ex.artist[ok], axis=1).mean() / ex.size
        return dict(cd=cd_j2j(joints, self.gt.joints, ex.size), mapped=float(mapped),
                    right=is_right_rig(joints, self.skeleton, self.gt, tolerance))


def mapped_artist_joints(skeleton: Skeleton, gt) -> np.ndarray:
    """(J, 3) the artist's joint mapped to each template joint through the correspondence (NaN rows:
    none), in the ground truth's frame."""
    artist = np.full((skeleton.n_joints, 3), np.nan)
    names = list(gt.all_names)
    for j, t in enumerate(skeleton.names):
        g = gt.correspondence.get(t)
        if g in names:
            artist[j] = gt.all_joints[names.index(g)]
    return artist


def _case(row: dict, skeleton: Skeleton, gt, tolerance: float) -> PlacementCase:
    joints = np.asarray(row["joints"], dtype=np.float64)
    basis = np.asarray(placement_basis(joints, skeleton.parents, np.asarray(row["depth"]),
                                       np.asarray(row["rotation"]), side_signs(skeleton)))
    artist = mapped_artist_joints(skeleton, gt)
    ex = PlacementExample(joints, basis, artist, np.asarray(gt.joints, np.float64), float(gt.L))
    return PlacementCase(row["model"], skeleton, ex, is_right_rig(joints, skeleton, gt, tolerance), gt)


def _unplaced_task(task) -> dict:
    model, shared, tables = task
    return unplaced_rig(model, shared, tables)


def build_cases(models: list[str] | None = None, *, settings: PlacementSettings | None = None,
                cache: str | Path | None = None, shared: str | Path | None = None, jobs: int | None = 1,
                scheduler=None, progress: bool = True, tables: dict[str, str] | None = None
                ) -> list[PlacementCase]:
    """The :class:`PlacementCase` of each dev artist model (default all of them) that rigs.

    ``cache``: a folder of one JSON row per model (:func:`unplaced_rig`), reused when present (rigs
    refined against a learned rest pose, ``tables``, go to a subfolder named by its digest).
    ``jobs`` / ``scheduler``: where the rigs run (:func:`rigjax.batch.run_tasks`).
    """
    s = PlacementSettings() if settings is None else settings
    models = dev_rigged_models() if models is None else list(models)
    for m in models:
        _rigged_corpus_name(m)  # refuse test models before anything runs
    root = shared_root(shared, dev_fallback=True)
    folder = Path(cache) if cache is not None else None
    if folder is not None and tables is not None:
        text = "".join(f"{k}:{Path(v).read_text()}" for k, v in sorted(tables.items()))
        folder = folder / f"rest-{hashlib.sha256(text.encode()).hexdigest()[:12]}"
    rows: dict[str, dict] = {}
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        for m in models:
            p = folder / f"{m}.json"
            if p.exists():
                rows[m] = json.loads(p.read_text())
    todo = [m for m in models if m not in rows]
    if todo:
        bar = progress_bar(range(len(todo)), progress, desc="placement rigs", unit="mesh")
        results = run_tasks(_unplaced_task, [(m, str(root), tables) for m in todo], jobs=jobs,
                            scheduler=scheduler)
        for (i, row), _ in zip(results, bar):
            if not isinstance(row, dict):
                raise ConfigError(f"learn placement: {todo[i]} failed: {getattr(row, 'message', row)}")
            rows[todo[i]] = row
            if folder is not None:  # as each finishes: a stopped run keeps what it did
                (folder / f"{todo[i]}.json").write_text(json.dumps(row) + "\n")
    skeletons: dict[str, Skeleton] = {}
    cases = []
    for m in models:
        row = rows[m]
        if "error" in row:
            if progress:
                print(f"[rigjax] placement: {m} does not rig ({row['error']}); left out", file=sys.stderr)
            continue
        skel = skeletons.setdefault(row["template"], load_skeleton(row["template"]))
        cases.append(_case(row, skel, dev_ground_truth(m, root), s.tolerance))
    return cases


def learn_placement(cases: list[PlacementCase], template: str,
                    settings: PlacementSettings | None = None) -> tuple[np.ndarray, dict]:
    """(J, K) placement coefficients of ``template`` from the right ``cases`` of it, and the fit's
    report (plus ``models``: those learned from)."""
    s = PlacementSettings() if settings is None else settings
    train = [c for c in cases if c.skeleton.name == template and c.right]
    if not train:
        raise ConfigError(f"learn placement: no right dev rig of template {template!r} to learn from")
    C, rep = fit_placement([c.example for c in train], train[0].skeleton.symmetric, ridge=s.ridge,
                           mapped_weight=s.mapped_weight, max_steps=s.max_steps)
    return C, {**rep, "models": [c.model for c in train]}


def validate(cases: list[PlacementCase], settings: PlacementSettings | None = None,
             folds: dict[str, str] | None = None) -> list[dict]:
    """Held-out scores: each case placed by a table learned without its fold.

    ``folds``: template -> ``"family"`` (leave one asset family out) or ``"model"`` (leave one model
    out); default family. Returns one row per case: ``model``, ``template``, ``family``, ``n_train``,
    ``before`` / ``after`` (:meth:`PlacementCase.scores`).
    """
    s = PlacementSettings() if settings is None else settings
    folds = folds or {}
    rows = []
    for c in cases:
        how = folds.get(c.skeleton.name, "family")
        if how not in ("family", "model"):
            raise ConfigError(f"validate: folds must be 'family' or 'model', got {how!r}")
        key = (lambda o: o.family) if how == "family" else (lambda o: o.model)
        train = [o for o in cases if o.skeleton.name == c.skeleton.name and key(o) != key(c)]
        C, _ = learn_placement(train, c.skeleton.name, s)
        rows.append(dict(model=c.model, template=c.skeleton.name, family=c.family, folds=how,
                         n_train=sum(o.right for o in train), before=c.scores(c.example.joints, s.tolerance),
                         after=c.scores(c.placed(C), s.tolerance)))
    return rows


def write_tables(cases: list[PlacementCase], out: str | Path, settings: PlacementSettings | None = None,
                 note: str = "", rest: dict[str, np.ndarray] | None = None) -> list[Path]:
    """Learn every template the cases hold and write ``out/<template>.toml`` (with ``rest[template]``
    (J, 3), the learned rest pose the cases were refined against, as its ``[rest]``); the paths."""
    s = PlacementSettings() if settings is None else settings
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in sorted({c.skeleton.name for c in cases}):
        C, rep = learn_placement(cases, name, s)
        skel = next(c.skeleton for c in cases if c.skeleton.name == name)
        text = (f"Learned by `rigjax learn placement` from {len(rep['models'])} right dev artist rigs\n"
                f"(ridge {s.ridge:g}, mapped_weight {s.mapped_weight:g}; loss {rep['loss_before']:.3f} -> "
                f"{rep['loss_after']:.3f}, {rep['steps']} BFGS steps).")
        path = folder / f"{name}.toml"
        path.write_text(placement_table(skel, C, text + ("\n" + note if note else ""),
                                        rest=(rest or {}).get(name)))
        paths.append(path)
    return paths


def _checked_settings(cfg: dict, section: str, cls, known: str, sec: dict | None = None):
    """``cls(**[section])`` with every key a field of ``cls`` and every value a non-negative number
    (ints for the int fields); ConfigError naming the file otherwise. ``known``: the keys listed."""
    where = cfg.get("_path", "<config>")
    sec = cfg.get(section, {}) if sec is None else sec
    fields = {f.name: f.type for f in dataclasses.fields(cls)}
    unknown = set(sec) - set(fields)
    if unknown:
        raise ConfigError(f"{where}: [{section}] unknown keys {sorted(unknown)} (known: {known})")
    values = {}
    for k, v in sec.items():
        kind = int if fields[k] == "int" else float
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            raise ConfigError(f"{where}: [{section}] {k} must be a non-negative number, got {v!r}")
        values[k] = kind(v)
    return cls(**values)


def placement_settings(cfg: dict) -> PlacementSettings:
    """The ``[learn]`` table of a placement learning configuration, checked."""
    known = ", ".join(f.name for f in dataclasses.fields(PlacementSettings))
    return _checked_settings(cfg, "learn", PlacementSettings, known)


def run_learn_placement(cfg: dict, out: str | Path | None = None, *, progress: bool = True,
                        shared: str | Path | None = None, jobs: int | None = 1,
                        scheduler=None) -> dict[str, np.ndarray]:
    """``rigjax learn placement``: learn a table per template from the configured dev rigs and write
    ``out/<template>.toml`` (None: print them on stdout). Returns ``{template: (J, K) coefficients}``."""
    where = cfg.get("_path", "<config>")
    data = cfg.get("data", {})
    models = data.get("models", "dev")
    if models == "dev":
        models = None
    elif not isinstance(models, list) or not all(isinstance(m, str) for m in models):
        raise ConfigError(f"{where}: [data] models must be \"dev\" or a list of dev artist models")
    settings = placement_settings(cfg)
    shared = shared if shared is not None else data.get("shared")
    rest, tables = _learn_rest_pose(cfg, models, shared, out, progress)
    cases = build_cases(models, settings=settings, cache=data.get("cache") or None, shared=shared,
                        jobs=jobs, scheduler=scheduler, progress=progress, tables=tables)
    learned = {}
    for name in sorted({c.skeleton.name for c in cases}):
        learned[name], rep = learn_placement(cases, name, settings)
        if progress:
            print(f"learn placement {name}: {len(rep['models'])} right rigs, loss "
                  f"{rep['loss_before']:.3f} -> {rep['loss_after']:.3f} ({rep['steps']} steps)",
                  file=sys.stderr)
    note = f"rigjax learn placement --config {where}"
    if out is None:
        for name, C in learned.items():
            skel = next(c.skeleton for c in cases if c.skeleton.name == name)
            sys.stdout.write(placement_table(skel, C, note, rest=rest.get(name)))
    else:
        for p in write_tables(cases, out, settings, note=note, rest=rest):
            if progress:
                print(f"wrote {p}", file=sys.stderr)
    return learned


def rest_settings(cfg: dict) -> tuple[bool, RestSettings]:
    """``[rest]`` of a placement learning configuration: whether to learn the template's rest pose
    first (``learn``) and its :class:`~rigjax.learn.proportions.RestSettings`, checked."""
    sec = dict(cfg.get("rest", {}))
    learn = sec.pop("learn", False)
    if not isinstance(learn, bool):
        raise ConfigError(f"{cfg.get('_path', '<config>')}: [rest] learn must be true or false")
    known = ", ".join(["learn", *sorted(f.name for f in dataclasses.fields(RestSettings))])
    return learn, _checked_settings(cfg, "rest", RestSettings, known, sec)


def _learn_rest_pose(cfg: dict, models, shared, out, progress: bool):
    """With ``[rest] learn``: the rest pose of each template learned from the dev rigs
    (:mod:`rigjax.learn.proportions`), written as rest-only tables (``out`` or a temporary folder) for
    the placement rigs to be refined against. Returns ({template: (J, 3)}, {template: table path}
    or None)."""
    learn, s = rest_settings(cfg)
    if not learn:
        return {}, None
    cases = build_rest_cases(models, shared=shared, progress=progress)
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="rigjax-rest-"))
    folder.mkdir(parents=True, exist_ok=True)
    rest, tables = {}, {}
    for name in sorted({c.skeleton.name for c in cases}):
        theta, rep = learn_rest(cases, name, s, progress=progress)
        skel = next(c.skeleton for c in cases if c.skeleton.name == name)
        rest[name] = np.asarray(rest_positions(skel, theta)) - np.asarray(skel.positions)
        if progress:
            print(f"learn rest {name}: {len(rep['models'])} right rigs, training CD-J2J "
                  f"{rep['loss'][0]:.3f} -> {rep['loss'][-1]:.3f}", file=sys.stderr)
        path = folder / f"{name}.toml"
        path.write_text(placement_table(skel, np.zeros((skel.n_joints, len(BASIS_NAMES))),
                                        "rest pose only (the placement is learned next)", rest=rest[name]))
        tables[name] = str(path)
    return rest, tables
