"""The persistent XLA compilation cache, on request only (the CLI turns it on by default), and
ahead-of-time exported kernels (:func:`exported_call`) beside it."""

from __future__ import annotations

import hashlib
import importlib.util
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

#: The folder of serialized ``jax.export`` kernels (None: off; see :func:`enable_compilation_cache`).
_AOT: dict[str, Any] = {"folder": None, "source": None}
#: {(name, tree, signature, x64, static): the deserialized kernel, jitted, or False where exporting
#: failed (then the kernel runs plainly)} of this process.
_LOADED: dict[tuple, Callable] = {}


def enable_compilation_cache(
    path: str | Path | None = None, min_compile_time_s: float = 0.0, aot: bool = True
) -> Path | None:
    """Persist XLA compilations across processes, so later runs recompile nothing already seen.

    ``path`` defaults to ``$RIGJAX_CACHE_DIR`` or ``~/.cache/rigjax/jax``. Nothing changes when
    ``RIGJAX_NO_CACHE=1`` is set or JAX already has a cache folder (the user's choice wins).
    This sets JAX's process-wide cache options: libraries should leave it to the application.
    Every compilation is kept by default (``min_compile_time_s=0``): a cold ``rigjax rig`` also
    compiles dozens of small eager ops and kernels, each cheaper to load than to compile.
    ``aot``: also keep the kernels that call :func:`exported_call` as serialized ``jax.export``
    modules in ``<folder>/aot`` (needs the flatbuffers package; ``RIGJAX_NO_AOT=1`` turns it off),
    so a new process neither traces nor lowers them. Returns the folder in use, or None.
    """
    if os.environ.get("RIGJAX_NO_CACHE"):
        return None
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    folder = Path(path or os.environ.get("RIGJAX_CACHE_DIR") or Path.home() / ".cache" / "rigjax" / "jax")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    aot = aot and not os.environ.get("RIGJAX_NO_AOT")
    if aot and importlib.util.find_spec("flatbuffers") is not None:  # jax.export's serialization needs it
        _AOT["folder"] = folder / "aot"
    return folder


def _source_key() -> str:
    """What a kernel's export depends on besides its arguments: JAX's version and rigjax's code
    (every module's bytes: an edit anywhere makes new exports rather than stale ones)."""
    if _AOT["source"] is None:
        h = hashlib.sha256(f"jax {jax.__version__} jaxlib {jax.lib.__version__}".encode())
        root = Path(__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
        _AOT["source"] = h.hexdigest()[:24]
    return _AOT["source"]


def _signature(x) -> tuple:
    """(shape, dtype, weak type) of an argument: what an export is specialised on."""
    try:
        return x.shape, x.dtype, bool(getattr(x, "weak_type", False))
    except AttributeError:  # a Python scalar
        a = jax.typeof(x)
        return a.shape, a.dtype, bool(a.weak_type)


def exported_call(name: str, fn: Callable, args: tuple, static: dict[str, Any] | None = None):
    """``fn(*args, **static)`` for a jitted ``fn`` whose ``static`` keywords are static arguments,
    through a serialized ``jax.export`` of it when the store is on (:func:`enable_compilation_cache`),
    else plainly.

    A process that finds the export on disk (same ``name``, static values, argument shapes and
    dtypes, x64 mode, JAX version and rigjax source) skips tracing and lowering ``fn`` (about 1 s
    for the refinement) and compiles the module, which the compilation cache then loads. The
    result is the same computation: the exported module is ``fn``'s own lowering. ``static``
    values need a ``repr`` that names their contents (numbers, strings, tuples, frozen
    dataclasses of those). Forward calls only: no derivatives through an export. For kernels
    called once or a few times a rig: a call of the deserialized module dispatches about 0.7 ms
    slower than the jitted function (measured on the search's kernels, called ~400 times a rig,
    where that costs more than the tracing it saves).
    """
    static = {} if static is None else static
    folder = _AOT["folder"]
    if folder is None:
        return fn(*args, **static)
    leaves, tree = jax.tree_util.tree_flatten(args)
    # A hashable key in memory; the file's name (a digest of its text) only when this process
    # meets the signature first.
    fast = (name, tree, tuple(map(_signature, leaves)), bool(jax.config.jax_enable_x64),
            tuple(sorted(static.items())))
    call = _LOADED.get(fast)
    if call is None:
        text = repr((name, _source_key(), fast[3], str(tree), fast[2], fast[4]))
        key = f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}"
        try:
            call = jax.jit(_load_or_export(folder / f"{key}.jaxexport", fn, tree, leaves, static).call)
        except Exception:  # noqa: BLE001 - an export is only a shortcut: anything it cannot do runs plainly
            call = False
        _LOADED[fast] = call
    if call is False:
        return fn(*args, **static)
    return call(*leaves)


def _load_or_export(path: Path, fn: Callable, tree, leaves, static) -> jax.export.Exported:
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # absent, or not an export (flatbuffers raises anything): export again
        pass

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(tree, xs), **static)

    exp = jax.export.export(jax.jit(flat))(*leaves)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(exp.serialize())
        os.replace(tmp, path)  # atomic: a concurrent worker reads the old file or the new one
    except OSError:
        pass  # a read-only cache: this process still uses the export
    return exp


def aot_enabled() -> bool:
    """Whether :func:`exported_call` goes through serialized exports in this process."""
    return _AOT["folder"] is not None

