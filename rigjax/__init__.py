"""rigjax: automatic rigging of 3D characters (Baran & Popovic 2007) as a differentiable JAX library."""

import jax as _jax

# The numeric core needs float64 (distance fields, implicit gradients); enable it once, here,
# before any array is created.
_jax.config.update("jax_enable_x64", True)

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

__version__ = "0.1.0"
