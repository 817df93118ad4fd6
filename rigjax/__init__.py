"""rigjax: automatic rigging of 3D characters (Baran & Popovic 2007) as a differentiable JAX library.

Importing rigjax changes nothing in JAX: its computations run in float64 inside
``jax.enable_x64(True)`` (see :mod:`rigjax._x64`), and the persistent compilation cache is on only
after :func:`enable_compilation_cache` (the ``rigjax`` command turns it on). The public names
below are loaded on first use, so ``import rigjax`` (and ``rigjax --help``) stays cheap.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "RigError": "errors", "ConfigError": "errors", "MeshError": "errors", "SkeletonError": "errors",
    "EmbeddingError": "errors", "RefinementError": "errors", "SkinningError": "errors",
    "MotionError": "errors",
    "Options": "params", "default_options": "params", "load_options": "params",
    "Skeleton": "skeleton", "ReducedSkeleton": "skeleton", "load_skeleton": "skeleton",
    "reduce_skeleton": "skeleton",
    "Mesh": "mesh", "load_mesh": "mesh", "mesh_from_arrays": "mesh",
    "Rig": "pipeline", "rig": "pipeline", "load_rig": "pipeline",
    "enable_compilation_cache": "_cache",
}
_SUBMODULES = {
    "batch", "deform", "demo", "errors", "evaluate", "field", "geometry", "graph", "io", "learn", "mesh",
    "motion", "params", "penalties", "pipeline", "placement", "preview", "procedural", "refine", "search",
    "skeleton", "skin", "spheres", "view",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'rigjax' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | _SUBMODULES)
