"""The persistent XLA compilation cache, on request only (the CLI turns it on by default),
ahead-of-time exported kernels (:func:`exported_call`) beside it, and the memory a run can give
back between its stages (:func:`release_memory`, also on request only)."""

from __future__ import annotations

import ctypes
import gc
import hashlib
import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

try:  # JAX's private caches of lowered modules (see release_memory); a version without them skips
    from jax._src import pjit as _pjit
    from jax._src.interpreters import pxla as _pxla
except ImportError:  # pragma: no cover - depends on the JAX version
    _pjit = _pxla = None

#: The folder of serialized ``jax.export`` kernels (None: off; see :func:`enable_compilation_cache`).
_AOT: dict[str, Any] = {"folder": None, "source": None}
#: {(name, tree, signature, x64, static): the deserialized kernel, jitted, or False where exporting
#: failed (then the kernel runs plainly)} of this process.
_LOADED: dict[tuple, Callable] = {}
#: Whether :func:`stage_done` releases memory (:func:`release_between_stages`; the CLI turns it on).
_RELEASE = {"between_stages": False}
#: The pipeline's stages that run one after another on one graph (once per template), between which
#: the discrete search's path tables are kept.
_SAME_GRAPH_STAGES = frozenset({"orient", "screen"})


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


def release_between_stages(on: bool = True) -> None:
    """Make :func:`stage_done` (called by :func:`rigjax.rig` after every stage) run
    :func:`release_memory`. Off by default: it empties caches of the whole process that make a
    next rig in the same process faster, which an application decides (``rigjax rig`` of one mesh
    turns it on)."""
    _RELEASE["between_stages"] = bool(on)


def stage_done(stage: str) -> None:
    """The pipeline's call after each stage (its name): :func:`release_memory` when turned on."""
    if _RELEASE["between_stages"]:
        release_memory(search_tables=stage not in _SAME_GRAPH_STAGES)


def release_memory(search_tables: bool = True, executables: bool = False) -> None:
    """Give back memory that no later computation needs; no result changes (what is dropped is
    made again when needed, only slower).

    - JAX keeps every lowered module (with its own MLIR context, about 1.3 MB even for one eager
      ``add``) beside its compiled executable; a rig lowers about 50 (tens of MB). The modules
      are dropped; the executables stay (a jitted call dispatches to them without lowering). A
      call that takes JAX's Python path again lowers and compiles anew (or loads from the
      persistent cache).
    - The kernels loaded by :func:`exported_call` (the refinement's: about 40 MB once loaded;
      called once a rig): a next call loads them again from disk (about 0.5 s).
    - ``search_tables``: the discrete search's path tables of the last graph (about 30 MB at
      1024 spheres, :mod:`rigjax.penalties`), rebuilt by a next search on that graph (~60 ms).
    - ``executables``: every compiled executable too (``jax.clear_caches()``, about 50 MB after a
      rig): for when no JAX computation follows (``rigjax rig`` before it saves).
    - glibc keeps freed heap pages (the stages' large temporaries) in the process:
      ``malloc_trim(0)`` returns them to the system.
    """
    if executables:
        jax.clear_caches()
    _clear_lowerings()
    if _LOADED:
        _LOADED.clear()
        gc.collect(1)  # the jitted wrappers sit in reference cycles: free their executables now
    paths = getattr(sys.modules.get(f"{__package__}.penalties"), "_PATHS", None)  # when imported
    if search_tables and paths is not None:
        paths.clear()
    _malloc_trim()


def _clear_lowerings() -> None:
    for owner, name in ((_pjit, "_pjit_lower"), (_pxla, "_cached_lowering_to_hlo")):
        clear = getattr(getattr(owner, name, None), "cache_clear", None)
        if clear is not None:
            clear()


def _malloc_trim() -> None:
    try:
        trim = ctypes.CDLL(None).malloc_trim  # glibc's; other C libraries have none
    except (OSError, AttributeError):
        return
    trim(0)
