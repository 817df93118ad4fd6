"""Stage parameters: one frozen, validated object per stage, built from TOML once at the edge.

The defaults live in one place, the packaged ``configs/stages.toml`` and
``configs/penalties/pinocchio2007.toml``; :func:`default_options` reads them (once) and
:func:`load_options` lays a user's TOML over them. Numeric functions take these objects as
arguments and never open files::

    import dataclasses, rigjax
    opts = rigjax.default_options()
    field_params = dataclasses.replace(opts.field, tolerance=0.005)
    disc = rigjax.spheres.discretize(mesh, field=field_params)

Every section and key is checked: an unknown name is a :class:`~rigjax.errors.ConfigError`
naming the file, the key and the nearest valid name; types and ranges are checked too, with
upper bounds on what a parameter can make the program allocate.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from ._config import packaged, read_toml
from .errors import ConfigError

__all__ = [
    "NormalizeParams", "SkeletonParams", "FieldParams", "MedialParams", "SpheresParams",
    "EmbeddingParams", "RefineParams", "SkinParams", "ProceduralParams", "MotionParams",
    "EvalParams", "GltfParams", "PreviewParams", "DemoParams", "OrientParams", "TemplateParams",
    "VerdictParams", "PlacementParams", "Weights", "Options",
    "default_options", "load_options", "DISCRETE_NAMES", "REFINE_NAMES",
]

class FrozenMap(Mapping):
    """A read-only, hashable, picklable mapping (table-valued parameters such as cue scales)."""

    __slots__ = ("_data",)

    def __init__(self, data=()):
        object.__setattr__(self, "_data", dict(data))

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self):
        return len(self._data)

    def __hash__(self):
        return hash(tuple(self._data.items()))

    def __eq__(self, other):
        return isinstance(other, Mapping) and dict(self) == dict(other)

    def __repr__(self):
        return f"FrozenMap({self._data!r})"

    def __reduce__(self):
        return (FrozenMap, (self._data,))


DISCRETE_NAMES = ("dist", "global_dot", "sym", "double", "foot", "dup", "dot", "extrem", "disjoint")
REFINE_NAMES = ("surface", "length", "orientation", "symmetry")


def _c(*, gt=None, ge=None, le=None, lt=None, choices=None, length=None, values=None):
    """A field with range metadata (checked by :func:`_build`); ``values="str"``: a table of names."""
    return field(metadata={"gt": gt, "ge": ge, "le": le, "lt": lt, "choices": choices, "length": length,
                           "values": values})


@dataclass(frozen=True)
class NormalizeParams:
    """Mesh intake: the mesh is centred in the unit cube with ``longest_side``."""

    longest_side: float = _c(gt=0, le=1)
    weld_tolerance: float = _c(ge=0, lt=0.1)
    degenerate_area: float = _c(ge=0, lt=0.1)
    overlap_check_max_faces: int = _c(ge=0)
    overlap_check_max_components: int = _c(ge=0)


@dataclass(frozen=True)
class SkeletonParams:
    default_scale: float = _c(gt=0, le=10)


@dataclass(frozen=True)
class FieldParams:
    """Octree distance field: split ``tolerance`` (normalized units), ``max_depth`` levels."""

    tolerance: float = _c(ge=5e-4, le=0.5)  # the lower bound keeps the octree within memory
    max_depth: int = _c(ge=1, le=12)


@dataclass(frozen=True)
class MedialParams:
    min_depth_factor: float = _c(ge=0, le=100)
    min_dot: float = _c(ge=-1, le=1)
    offset_factor: float = _c(gt=0, le=1)


@dataclass(frozen=True)
class SpheresParams:
    max_spheres: int = _c(ge=1, le=20000)
    graph_samples: int = _c(ge=2, le=10000)
    graph_depth_fraction: float = _c(ge=0, le=1)
    bridge_radius_factor: float = _c(ge=1, le=4)
    bridge_gap: float = _c(ge=0, le=0.5)
    drop_component_fraction: float = _c(ge=0, le=1)


@dataclass(frozen=True)
class EmbeddingParams:
    """Discrete embedding (:mod:`rigjax.search`); ``beam_width = 0`` is the exact search, proved
    optimal within ``exact_max_expansions`` expanded states (a budget in work, not seconds: the
    same result at any machine load). ``exact_time_limit`` > 0 also stops it after that many
    seconds (a safety net; 0 = none, the default; ``report["stopped_by"] = "time"`` when it did)."""

    fat_count: int = _c(ge=1, le=20000)
    dist_play_factor: float = _c(ge=0, le=10)
    budget: float = _c(gt=0)
    single_term_cap: float = _c(gt=0)
    beam_width: int = _c(ge=0, le=100000)
    double_min_radius: float = _c(ge=0, le=1)
    nomatch: float = _c(gt=0)
    reject_value: float = _c(gt=0)
    pop_batch: int = _c(ge=1, le=4096)
    exact_seed_beam: int = _c(ge=1, le=100000)
    exact_max_expansions: int = _c(ge=1, le=1 << 30)
    exact_time_limit: float = _c(ge=0, le=86400)
    kernel_chunk: int = _c(ge=16, le=1 << 16)
    kernel_chunk_small: int = _c(ge=16, le=1 << 16)
    state_pad: int = _c(ge=1, le=4096)
    midline_factor: float = _c(ge=0, le=100)


@dataclass(frozen=True)
class RefineParams:
    """Continuous refinement (:mod:`rigjax.refine`): penalty constants, smoothing, solver."""

    samples_per_bone: int = _c(ge=1, le=100)
    dead_zone: float = _c(ge=0, le=1)
    depth_offset: float = _c(ge=0, le=1)
    medial_cap: float = _c(ge=0, le=1)
    length_eps: float = _c(gt=0)
    length_clamp: float = _c()
    length_floor: float = _c(ge=0)
    sym_floor: float = _c(ge=0)
    sym_eps: float = _c(gt=0)
    angle_offset: float = _c(ge=0)
    angle_flip: float = _c(ge=0)
    tau_distance: float = _c(ge=0, le=1)
    tau_gate: float = _c(ge=0, le=1)
    tau_ratio: float = _c(ge=0, le=10)
    tau_angle: float = _c(ge=0, le=1)
    tau_flip: float = _c(ge=0, le=1)
    tau_medial: float = _c(ge=0, le=1)
    candidates: int = _c(ge=1, le=1 << 16)
    candidate_groups: int = _c(ge=1, le=100)
    group_candidates: int = _c(ge=1, le=1 << 16)
    candidate_radius: float = _c(gt=0, le=10)
    bisection_steps: int = _c(ge=1, le=64)
    max_rounds: int = _c(ge=0, le=100)
    medial_bucket: int = _c(ge=0, le=1 << 20)
    solver: str = _c(choices=("lbfgs", "bfgs", "nonlinear_cg"))
    history_length: int = _c(ge=1, le=1000)
    max_steps: int = _c(ge=1, le=100000)
    rtol: float = _c(gt=0, lt=1)
    atol: float = _c(gt=0, lt=1)
    final_max_steps: int = _c(ge=1, le=100000)
    final_rtol: float = _c(gt=0, lt=1)
    final_atol: float = _c(gt=0, lt=1)


@dataclass(frozen=True)
class SkinParams:
    """Bone heat (:mod:`rigjax.skin`)."""

    heat_weight: float = _c(gt=0)
    visibility_tolerance: float = _c(ge=0, le=1)
    cone_dot: float = _c(ge=-1, le=1)
    tie_factor: float = _c(ge=1, le=2)
    min_weight: float = _c(ge=0, lt=1)
    max_weight: float = _c(gt=0, le=1)
    visibility_steps: int = _c(ge=1, le=10000)
    cot_epsilon: float = _c(ge=0, le=1)
    distance_epsilon: float = _c(gt=0, le=1)
    area_epsilon: float = _c(ge=0, le=1)
    sign_type: str = _c(choices=("fast_winding_number", "winding_number", "pseudonormal"))
    lipschitz_skip: bool = _c()
    progress_vertices: int = _c(ge=0)
    solve_bones: int = _c(ge=1, le=1000)
    walk_chunk: int = _c(ge=1)
    decimate_vertices: int = _c(ge=0)
    decimate_faces: int = _c(ge=1000)


@dataclass(frozen=True)
class ProceduralParams:
    """Procedural test characters (:mod:`rigjax.procedural`); ``biped`` / ``quadruped`` map
    dimension names to lengths (about metres)."""

    segments: int = _c(ge=4, le=512)
    variation: float = _c(ge=0, lt=1)
    biped: FrozenMap = _c(gt=0)
    quadruped: FrozenMap = _c(gt=0)


@dataclass(frozen=True)
class MotionParams:
    pinocchio_fps: float = _c(gt=0)
    pinocchio_unit: float = _c(gt=0)
    pinocchio_axis: tuple[float, ...] = _c(length=3)
    pinocchio_angle: float = _c()
    pinocchio_foot_pitch_deg: float = _c(ge=-90, le=90)


@dataclass(frozen=True)
class EvalParams:
    min_weight: float = _c(ge=0, lt=1)
    rel_weight: float = _c(ge=0, le=1)
    b2b_step: float = _c(ge=1e-4, le=1)
    map_samples: int = _c(ge=2, le=10000)
    gt_select: str = _c(choices=("weighted", "all", "weighted_or_rigid"))


@dataclass(frozen=True)
class GltfParams:
    max_influences: int = _c(ge=1, le=8)


@dataclass(frozen=True)
class PreviewParams:
    size: tuple[int, ...] = _c(length=2, ge=16, le=8192)
    view: tuple[float, ...] = _c(length=2)
    max_faces: int = _c(ge=1, le=10_000_000)


@dataclass(frozen=True)
class DemoParams:
    walk_frames: int = _c(ge=1, le=10000)
    walk_fps: float = _c(gt=0, le=1000)
    walk_swing_deg: float = _c(ge=-180, le=180)
    walk_knee_deg: float = _c(ge=-180, le=180)
    walk_arm_deg: float = _c(ge=-180, le=180)


@dataclass(frozen=True)
class OrientParams:
    """Orientation search (:mod:`rigjax.orient`).

    yaw_degrees : extra yaws tried about the chosen up axis (for the best axis frame and its
        180-degree partner). beam_width : beam of each frame's screening search (no exact fallback).
    human_cues / fourleg_cues : front/back cue name -> scale (a cue difference d votes tanh(d / scale);
        ``penalty`` is the partner frame's discrete penalty minus this frame's). Chosen on dev.
    yaw_margin : a yawed pair replaces the unyawed one only if its penalty is below
        ``(1 - yaw_margin)`` times the unyawed pair's.
    rescue_frames, rescue_max_expansions, rescue_max_partial : a frame whose screening beam dies
        (every beam state a dead end: common on many-part characters) is searched again by the
        exact best-first search within ``rescue_max_expansions`` states, at most ``rescue_frames``
        frames per search, lowest dead-end partial penalty first, only while that partial is below
        both the best complete penalty found and ``rescue_max_partial``; when the exact search
        finds nothing, a beam of ``rescue_beam_width``.
    mirror_samples, mirror_directions : surface samples and candidate plane normals of
        :func:`rigjax.orient.mirror_plane`. mirror_max_residual : a mirror plane is used only with a
        residual at most this (0: never); mirror_min_snap_degrees : a smaller snap is not made;
        mirror_max_angle : then the frames whose x axis is within this of its normal (degrees)
        are searched first and count as the axis runner-up; mirror_overrule : another frame
        overrules the plane only with a penalty below this fraction of the best of those.
    """

    yaw_degrees: tuple[float, ...] = _c(ge=-180, le=180)
    beam_width: int = _c(ge=1, le=4096)
    yaw_margin: float = _c(ge=0, lt=1)
    rescue_frames: int = _c(ge=0, le=64)
    rescue_max_expansions: int = _c(ge=1, le=10_000_000)
    rescue_max_partial: float = _c(gt=0)
    rescue_beam_width: int = _c(ge=1, le=4096)
    human_cues: FrozenMap = _c(gt=0)
    fourleg_cues: FrozenMap = _c(gt=0)
    mirror_samples: int = _c(ge=100, le=1_000_000)
    mirror_directions: int = _c(ge=1, le=100_000)
    mirror_max_residual: float = _c(ge=0)
    mirror_min_snap_degrees: float = _c(ge=0, le=45)
    mirror_max_angle: float = _c(ge=0, le=90)
    mirror_overrule: float = _c(gt=0, le=1)


@dataclass(frozen=True)
class TemplateParams:
    """``skeleton="auto"`` (:mod:`rigjax.template_select`): the built-in templates tried, each
    template's median right-rig penalty, and whether scores are normalised by it. ``variants``:
    template -> the template it varies (tried only when that one ranks first). ``min_span`` /
    ``span_tie_gap``: a collapsed best template loses a near tie to one that spans the mesh;
    ``variant_margin``: a variant ranks above its base only when it scores this fraction lower;
    ``max_foot_lift`` / ``ground_overrule``: a best template whose feet are off the ground loses to
    one standing on it unless it scores below this fraction of that one's
    (:func:`rigjax.template_select.rank_templates`)."""

    candidates: tuple[str, ...] = _c()
    variants: FrozenMap = _c(values="str")
    typical_penalty: FrozenMap = _c(gt=0)
    min_penalty: float = _c(ge=0)
    normalize: bool = _c()
    min_span: float = _c(ge=0, le=2)
    span_tie_gap: float = _c(ge=0)
    variant_margin: float = _c(ge=0, le=1)
    max_foot_lift: float = _c(ge=0)
    ground_overrule: float = _c(gt=0, le=1)


@dataclass(frozen=True)
class VerdictParams:
    """Thresholds of the rig verdict (:mod:`rigjax.verdict`), chosen on dev."""

    max_penalty: float = _c(gt=0)
    max_penalty_ratio: float = _c(gt=0)
    max_basis: FrozenMap = _c(ge=0)
    min_span: float = _c(ge=0, le=1)
    max_outside: float = _c(ge=0, le=1)
    max_midline_cross: float = _c(ge=0)
    max_asymmetry: float = _c(ge=0)
    min_front_score: float = _c()
    min_axis_gap: float = _c()
    max_mirror_angle: float = _c(ge=0, le=90)
    min_template_gap: float = _c()
    not_exact_is_doubtful: bool = _c()


@dataclass(frozen=True)
class PlacementParams:
    """Learned joint placement after refinement (:mod:`rigjax.placement`; not in the original).
    ``leaves``: also move the leaf joints (head, hands, feet, tail). ``rest_pose``: the refinement
    sees the template's learned rest pose (the table's ``[rest]``, :mod:`rigjax.learn.proportions`;
    independent of ``enabled``). ``tables``: template name -> a
    placement TOML of one's own (default: the packaged ``configs/placement/<template>.toml``)."""

    enabled: bool = _c()
    leaves: bool = _c()
    inside_steps: int = _c(ge=0, le=30)
    rest_pose: bool = _c()
    tables: FrozenMap = _c(values="str")


@dataclass(frozen=True)
class Weights:
    """Penalty weights: ``discrete`` (9,) in :data:`DISCRETE_NAMES` order, ``refine`` (4,) in
    :data:`REFINE_NAMES` order; finite and non-negative."""

    discrete: tuple[float, ...] = _c(length=9, ge=0)
    refine: tuple[float, ...] = _c(length=4, ge=0)


_STAGES: dict[str, type] = {
    "normalize": NormalizeParams, "skeleton": SkeletonParams, "field": FieldParams,
    "medial": MedialParams, "spheres": SpheresParams, "embedding": EmbeddingParams,
    "refine": RefineParams, "skin": SkinParams, "procedural": ProceduralParams,
    "motion": MotionParams, "eval": EvalParams, "gltf": GltfParams, "preview": PreviewParams,
    "demo": DemoParams, "orient": OrientParams, "template": TemplateParams, "verdict": VerdictParams,
    "placement": PlacementParams,
}


@dataclass(frozen=True)
class Options:
    """Every stage's parameters and the penalty weights: what one run of the pipeline uses."""

    normalize: NormalizeParams
    skeleton: SkeletonParams
    field: FieldParams
    medial: MedialParams
    spheres: SpheresParams
    embedding: EmbeddingParams
    refine: RefineParams
    skin: SkinParams
    procedural: ProceduralParams
    motion: MotionParams
    eval: EvalParams
    gltf: GltfParams
    preview: PreviewParams
    demo: DemoParams
    orient: OrientParams
    template: TemplateParams
    verdict: VerdictParams
    placement: PlacementParams
    weights: Weights
    source: str = "defaults"

    def replace(self, **changes) -> Options:
        """A copy with whole sections replaced, e.g. ``opts.replace(field=FieldParams(...))``."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# Validation


def _nearest(name: str, valid) -> str:
    m = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.5)
    return f" (did you mean {m[0]!r}?)" if m else f" (valid: {', '.join(sorted(valid))})"


def _number(value, where: str, integer: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{where} must be {kind}, got {value!r}")
    if integer and not isinstance(value, int):
        if float(value).is_integer():
            return int(value)
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    return int(value) if integer else float(value)


def _check_range(x, meta, where: str):
    for key, ok, word in (
        ("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
        ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<="),
    ):
        bound = meta.get(key)
        if bound is not None and not ok(x, bound):
            raise ConfigError(f"{where} must be {word} {bound}, got {x!r}")


def _value(tp, value, meta, where: str, default=None):
    """``value`` checked and converted to the field type ``tp``."""
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{where} must be one of {', '.join(choices)}, got {value!r}")
        return value
    if tp in (int, float):
        x = _number(value, where, tp is int)
        _check_range(x, meta, where)
        return x
    if typing.get_origin(tp) is tuple:
        (inner, _) = typing.get_args(tp)
        if inner is str:
            if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{where} must be a list of strings, got {value!r}")
            return tuple(value)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list of numbers, got {value!r}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ConfigError(f"{where} must have {n} numbers, got {len(value)}")
        out = tuple(_number(v, f"{where}[{i}]", inner is int) for i, v in enumerate(value))
        for i, x in enumerate(out):
            _check_range(x, meta, f"{where}[{i}]")
        return out
    if tp is FrozenMap:
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table, got {value!r}")
        base = dict(default or {})
        if meta.get("values") == "str":  # a table of names: any keys, string values
            if not all(isinstance(v, str) for v in value.values()):
                raise ConfigError(f"{where} must be a table of strings, got {value!r}")
            return FrozenMap(dict(value))
        for k, v in value.items():
            if default is not None and k not in default:
                raise ConfigError(f"{where}: unknown key {k!r}{_nearest(k, default)}")
            x = _number(v, f"{where}.{k}", False)
            _check_range(x, meta, f"{where}.{k}")
            base[k] = x
        return FrozenMap(base)
    raise TypeError(tp)  # pragma: no cover - a field type this module does not know


def _build(cls, data: dict, where: str, base=None):
    """An instance of the dataclass ``cls`` from ``data`` (every field when ``base`` is None,
    else the fields given, over ``base``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            raise ConfigError(f"{where}: unknown key {k!r}{_nearest(k, fields)}")
    values = {}
    for name, f in fields.items():
        default = getattr(base, name) if base is not None else None
        if name in data:
            values[name] = _value(hints[name], data[name], f.metadata, f"{where}.{name}", default)
        elif base is not None:
            values[name] = default
        else:
            raise ConfigError(f"{where}: missing key {name!r}")
    return cls(**values)


def _weights(data: dict, where: str, base: Weights | None) -> Weights:
    """The weights of a penalties-style file: ``[discrete] weights`` / ``[refine] weights``."""
    given = {}
    for section in ("discrete", "refine"):
        sec = data.get(section)
        if isinstance(sec, dict) and "weights" in sec:
            given[section] = sec["weights"]
    return _build(Weights, given, f"{where}: weights", base)


def _parse(data: dict, where: str, base: Options | None) -> Options:
    """An :class:`Options` from a stages/penalties-style table laid over ``base``."""
    valid = set(_STAGES) | {"discrete"}
    for k, v in data.items():
        if k not in valid and not isinstance(v, dict):
            homes = [n for n, cls in _STAGES.items() if k in {f.name for f in dataclasses.fields(cls)}]
            hint = f": put it under [{homes[0]}]" if homes else ""
            raise ConfigError(f"{where}: top-level key {k!r} must be inside a table{hint}")
        if k not in valid:
            raise ConfigError(f"{where}: unknown section [{k}]{_nearest(k, valid)}")
        if not isinstance(v, dict):
            raise ConfigError(f"{where}: {k!r} must be a table [{k}], got {v!r}")
    disc = data.get("discrete", {})
    for k in disc:
        if k not in ("weights", "names"):
            raise ConfigError(f"{where}: [discrete] unknown key {k!r}{_nearest(k, ('weights', 'names'))}")
    for section, names in (("discrete", DISCRETE_NAMES), ("refine", REFINE_NAMES)):
        given = data.get(section, {}).get("names")
        if given is not None and tuple(given) != names:
            raise ConfigError(f"{where}: [{section}] names must be {list(names)}, got {given!r}")
    sections = {}
    for name, cls in _STAGES.items():
        sec = {k: v for k, v in data.get(name, {}).items()
               if not (name == "refine" and k in ("weights", "names"))}
        prev = getattr(base, name) if base is not None else None
        if base is None and name not in data:
            raise ConfigError(f"{where}: missing section [{name}]")
        sections[name] = _build(cls, sec, f"{where}: [{name}]", prev)
    weights = _weights(data, where, base.weights if base is not None else None)
    return Options(**sections, weights=weights, source=where)


@cache
def default_options() -> Options:
    """The packaged defaults: ``configs/stages.toml`` and the paper's weights
    (``configs/penalties/pinocchio2007.toml``). Read once per process."""
    stages_path = packaged("stages.toml")
    data = dict(read_toml(stages_path))
    pen = read_toml(packaged("penalties", "pinocchio2007.toml"))
    for section in ("discrete", "refine"):
        data.setdefault(section, {})
        data[section] = {**data[section], "weights": pen[section]["weights"]}
    return _parse(data, str(stages_path), None)


def load_options(path: str | Path | None = None, base: Options | None = None) -> Options:
    """The defaults (or ``base``) updated by a user TOML.

    The file may hold ``[discrete] weights = [9 numbers]``, ``[refine] weights = [4 numbers]``
    and any section of ``stages.toml`` with some of its keys. ``path=None`` gives the base; a bare
    name of ``configs/penalties/`` (``"pinocchio2007"``: the paper's weights and no learned joint
    placement, the 2007 method) loads that packaged file.
    Raises :class:`ConfigError` naming the file and the key for anything unknown or out of range.
    """
    base = default_options() if base is None else base
    if path is None:
        return base
    named = packaged("penalties", f"{path}.toml")
    if isinstance(path, str) and not Path(path).exists() and named.is_file():
        path = named  # a packaged configuration by name: "pinocchio2007" (the 2007 method), "learned_dev"
    return _parse(read_toml(path), str(path), base)


def options_from_dict(data: dict[str, Any], base: Options | None = None, where: str = "options") -> Options:
    """Like :func:`load_options` from an in-memory table (same sections and keys)."""
    return _parse(data, where, default_options() if base is None else base)


def as_dict(obj) -> dict[str, Any]:
    """A JSON-friendly dict of a parameter object (for reports)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = as_dict(v)
        elif isinstance(v, FrozenMap):
            v = dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out
