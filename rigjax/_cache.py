"""The persistent XLA compilation cache, on request only (the CLI turns it on by default)."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def enable_compilation_cache(path: str | Path | None = None, min_compile_time_s: float = 0.0) -> Path | None:
    """Persist XLA compilations across processes, so later runs recompile nothing already seen.

    ``path`` defaults to ``$RIGJAX_CACHE_DIR`` or ``~/.cache/rigjax/jax``. Nothing changes when
    ``RIGJAX_NO_CACHE=1`` is set or JAX already has a cache folder (the user's choice wins).
    This sets JAX's process-wide cache options: libraries should leave it to the application.
    Every compilation is kept by default (``min_compile_time_s=0``): a cold ``rigjax rig`` also
    compiles dozens of small eager ops and kernels, each cheaper to load than to compile.
    Returns the folder in use, or None.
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
    return folder
