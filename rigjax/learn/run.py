"""``rigjax learn``: learning configurations (``configs/learn/*.toml``), the run, its tables and
the weights TOML it writes.

A learning configuration has ``[data]`` (:func:`rigjax.learn.data.build_examples`), ``[learn]``
(the fields of :class:`~rigjax.learn.discrete.DiscreteSettings` or
:class:`~rigjax.learn.refine_weights.RefineSettings`, plus ``init`` = uniform | paper | a weights
TOML and ``uniform``), optional ``refine_params`` (``[refine]`` keys of ``stages.toml`` for the
refinement solve), ``[eval]`` (``enabled``, ``beam_width``, extra ``data``) and variant sections
(``[small]``) merged over the rest on request.
"""

from __future__ import annotations

import dataclasses
import difflib
import sys
import typing
from pathlib import Path

import numpy as np

from .._config import read_toml
from .._x64 import float64
from ..errors import ConfigError
from ..evaluate import shared_root
from ..params import (
    DISCRETE_NAMES,
    REFINE_NAMES,
    RefineParams,
    default_options,
    load_options,
    options_from_dict,
)
from ._common import LearnResult
from .data import Example, build_examples
from .discrete import DiscreteSettings, evaluate_discrete, learn_discrete
from .placement import run_learn_placement
from .refine_weights import RefineSettings, evaluate_refine, learn_refine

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


_MISSING = object()


def _get(cfg: dict, section: str, key: str, kind=None, default=_MISSING):
    where = cfg.get("_path", "<config>")
    sec = cfg.get(section, {})
    if not isinstance(sec, dict):
        raise ConfigError(f"{where}: [{section}] must be a table")
    if key not in sec:
        if default is _MISSING:
            raise ConfigError(f"{where}: [{section}] {key} is missing")
        return default
    v = sec[key]
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if kind is not None and (not isinstance(v, kind) or (kind in (int, float) and isinstance(v, bool))):
        name = getattr(kind, "__name__", str(kind))
        raise ConfigError(f"{where}: [{section}] {key} must be {name}, got {v!r}")
    return v


_INIT_KEYS = ("init", "uniform")


def _settings(cls, cfg: dict):
    """``cls`` (a settings dataclass) from ``cfg["learn"]``: fields without a default are required;
    unknown keys are errors."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    learn = cfg.get("learn", {})
    for k in learn if isinstance(learn, dict) else ():
        if k not in fields and k not in _INIT_KEYS:
            near = difflib.get_close_matches(k, list(fields) + list(_INIT_KEYS), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ConfigError(f"{cfg.get('_path', '<config>')}: [learn] unknown key {k!r}{hint}")
    values = {}
    for name, f in fields.items():
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        v = _get(cfg, "learn", name, hints[name], None if has_default else _MISSING)
        if v is not None:
            values[name] = v
    try:
        return cls(**values)
    except ConfigError as e:
        raise ConfigError(f"{cfg.get('_path', '<config>')}: {e}") from None


def discrete_settings(cfg: dict) -> DiscreteSettings:
    """The :class:`DiscreteSettings` of a loaded configuration (:func:`load_config`)."""
    return _settings(DiscreteSettings, cfg)


def refine_settings(cfg: dict) -> RefineSettings:
    """The :class:`RefineSettings` of a loaded configuration (:func:`load_config`)."""
    return _settings(RefineSettings, cfg)


def refine_params(cfg: dict) -> RefineParams:
    """The refinement solve's parameters: the defaults updated by the configuration's
    ``refine_params`` table (validated like ``[refine]`` of a user TOML)."""
    table = cfg.get("refine_params") or {}
    return options_from_dict({"refine": table}, where=f"{cfg.get('_path', '<config>')}: refine_params").refine


def initial_weights(cfg: dict, what: str) -> np.ndarray:
    """``[learn] init``: ``uniform`` (every weight ``[learn] uniform``, default the paper's mean;
    the default for discrete), ``paper`` (the default for refine) or a weights TOML (relative to
    the configuration's folder). (9,) for discrete, (4,) for refine."""
    paper = default_options().weights
    paper = np.asarray(paper.discrete if what == "discrete" else paper.refine)
    init = _get(cfg, "learn", "init", str, "uniform" if what == "discrete" else "paper")
    if init == "uniform":
        return np.full(len(paper), _get(cfg, "learn", "uniform", float, float(np.mean(paper))))
    if init == "paper":
        return paper.copy()
    p = Path(init)
    w = load_options(p if p.is_absolute() else Path(cfg.get("_path", ".")).parent / p).weights
    return np.asarray(w.discrete if what == "discrete" else w.refine)


# ---------------------------------------------------------------------------------------------------
# the weights TOML and the tables


def _fmt_list(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def weights_toml(discrete, refine, comment: str = "") -> str:
    """A penalty-weights TOML (``[discrete]`` and ``[refine]`` ``names`` and ``weights``), readable by
    :func:`rigjax.params.load_options` and ``rigjax rig --config``."""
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
        lines = ["  it        loss      rmse   grad_norm  dropped  weights"]
        for r in result.curve:
            w = " ".join(f"{x:.4g}" for x in r["weights"])
            lines.append(
                f"{r['iteration']:4d} {r['loss']:11.4e} {r['rmse']:9.5f} {r['grad_norm']:11.3e}"
                f" {r['n_dropped']:8d}  {w}"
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
        lines = [f"{'weights':10s} {'n':>4s} {'rmse':>9s} {'mean_err':>9s} {'start_err':>9s} {'unconv':>6s}"]
        for k, e in table.items():
            lines.append(
                f"{k:10s} {e['n']:4d} {e['rmse']:9.5f} {e['mean_error']:9.5f} {e['start_error']:9.5f} "
                f"{e['unconverged']:6d}"
            )
    return "\n".join(lines)


@float64
def compare(
    what: str,
    examples: list[Example],
    weights: dict[str, np.ndarray],
    *,
    tau: float | None = None,
    beam_width: int | None = None,
    refine: RefineParams | None = None,
) -> dict:
    """``{label: evaluation}`` of several weight vectors on ``examples`` (dev):
    :func:`evaluate_discrete` (needs ``tau``; ``beam_width``) or :func:`evaluate_refine`
    (``refine`` parameters)."""
    if what == "discrete" and tau is None:
        raise ValueError("compare('discrete', ...) needs tau")
    out = {}
    for label, w in weights.items():
        if what == "discrete":
            out[label] = evaluate_discrete(examples, w, tau, beam_width)
        else:
            out[label] = evaluate_refine(examples, w, refine)
    return out


# ---------------------------------------------------------------------------------------------------
# the CLI core


@float64
def run_learn(
    what: str,
    config: str | Path,
    out: str | Path | None = None,
    *,
    variant: str | None = None,
    overrides: dict | None = None,
    progress: bool = True,
    shared: str | Path | None = None,
    jobs: int | None = 1,
    scheduler=None,
) -> LearnResult | dict:
    """``rigjax learn discrete|refine|placement``: learn, write the weights TOML (placement: the
    tables, ``out`` a folder; returns ``{template: coefficients}``, see
    :func:`rigjax.learn.placement.run_learn_placement`), report on stderr.

    Parameters
    ----------
    what : ``"discrete"`` or ``"refine"``. config : a ``configs/learn/*.toml``. out : the weights
        TOML to write (the other section is the paper's); None prints it on stdout.
    variant : a section of the config merged over it (``"small"``). overrides : nested dict merged
        last. progress : tqdm bars and the tables on stderr. shared : the shared data root for
        reference and rigged examples (default ``[data] shared``, ``$RIGJAX_SHARED``, else
        ``../shared`` of the working directory: a development checkout). jobs / scheduler: build
        the examples on worker processes or a Dask cluster (:func:`rigjax.batch.run_tasks`).

    Returns the :class:`LearnResult`; ``extra["comparison"]`` holds the dev evaluation
    (``[eval] enabled``): uniform / paper / learned (discrete) or paper / learned (refine).
    """
    if what not in ("discrete", "refine", "placement"):
        raise ConfigError(f"learn: what must be 'discrete', 'refine' or 'placement', got {what!r}")
    cfg = load_config(config, variant, overrides)
    if what == "placement":
        return run_learn_placement(cfg, out, progress=progress, shared=shared, jobs=jobs, scheduler=scheduler)
    data = cfg.get("data")
    if not isinstance(data, dict):
        raise ConfigError(f"{config}: no [data] table")
    settings = discrete_settings(cfg) if what == "discrete" else refine_settings(cfg)
    rparams = refine_params(cfg)
    w0 = initial_weights(cfg, what)
    root = shared_root(shared if shared is not None else data.get("shared"), dev_fallback=True)
    examples = build_examples(data, progress, shared=root, jobs=jobs, scheduler=scheduler)
    if what == "discrete":
        res = learn_discrete(examples, settings, weights0=w0, progress=progress)
    else:
        res = learn_refine(examples, settings, weights0=w0, refine=rparams, progress=progress)
    paper = default_options().weights
    log = sys.stderr if progress else None
    if log:
        print(f"learn {what}: {len(res.examples)} examples, {res.seconds:.1f} s", file=log)
        for k, v in res.excluded.items():
            print(f"  excluded {k}: {v}", file=log)
        print(format_curve(res), file=log)
    ev = cfg.get("eval", {})
    if ev.get("enabled", True):
        extra = []
        if ev.get("data"):
            extra = build_examples(_merge(data, ev["data"]), progress, shared=root, jobs=jobs,
                                   scheduler=scheduler)
        names = {e.name for e in examples}
        evs = examples + [e for e in extra if e.name not in names]
        if what == "discrete":
            uniform = _get(cfg, "learn", "uniform", float, float(np.mean(paper.discrete)))
            table = {"uniform": np.full(9, uniform), "paper": np.asarray(paper.discrete)}
            table["learned"] = res.weights
            comparison = compare(what, evs, table, tau=settings.tau, beam_width=ev.get("beam_width"))
        else:
            table = {"paper": np.asarray(paper.refine), "learned": res.weights}
            comparison = compare(what, evs, table, refine=rparams)
        res.extra["comparison"] = comparison
        if log:
            print(f"dev evaluation ({len(evs)} examples):", file=log)
            print(format_comparison(res.extra["comparison"], what), file=log)
    disc = res.weights if what == "discrete" else paper.discrete
    ref = res.weights if what == "refine" else paper.refine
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
