"""rigjax: automatic rigging of 3D characters (Baran & Popovic 2007) as a differentiable JAX library."""

import jax as _jax

# The numeric core needs float64 (distance fields, implicit gradients); enable it once, here,
# before any array is created.
_jax.config.update("jax_enable_x64", True)


def _enable_compilation_cache() -> None:
    """Persist XLA compilations across processes (cold starts recompile nothing already seen).

    Uses ``$RIGJAX_CACHE_DIR`` or ``~/.cache/rigjax/jax``; ``RIGJAX_NO_CACHE=1`` disables it, and
    a cache directory the user configured for JAX is left alone.
    """
    import os
    from pathlib import Path

    if os.environ.get("RIGJAX_NO_CACHE") or _jax.config.jax_compilation_cache_dir:
        return
    path = Path(os.environ.get("RIGJAX_CACHE_DIR", Path.home() / ".cache" / "rigjax" / "jax"))
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    _jax.config.update("jax_compilation_cache_dir", str(path))
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


_enable_compilation_cache()

from .errors import (  # noqa: E402
    ConfigError as ConfigError,
    EmbeddingError as EmbeddingError,
    MeshError as MeshError,
    MotionError as MotionError,
    RefinementError as RefinementError,
    RigError as RigError,
    SkeletonError as SkeletonError,
    SkinningError as SkinningError,
)
from .skeleton import (  # noqa: E402
    ReducedSkeleton as ReducedSkeleton,
    Skeleton as Skeleton,
    load_skeleton as load_skeleton,
    reduce_skeleton as reduce_skeleton,
)


from .mesh import Mesh as Mesh, load_mesh as load_mesh, mesh_from_arrays as mesh_from_arrays
from .pipeline import Rig as Rig, load_rig as load_rig, rig as rig
__version__ = "0.1.0"
