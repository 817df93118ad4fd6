"""Relearning the penalty weights (dev data only): the nine discrete weights by max-margin
(:mod:`rigjax.learn.discrete`), the four refinement weights by gradient through the refinement
solve (:mod:`rigjax.learn.refine_weights`), on examples of :mod:`rigjax.learn.data`;
:mod:`rigjax.learn.run` is ``rigjax learn`` (configurations, tables, the weights TOML).

Hyper-parameters: ``configs/learn/discrete.toml``, ``configs/learn/refine.toml``. Units:
normalized (the mesh's longest side 0.9).
"""

from ..params import DISCRETE_NAMES, REFINE_NAMES
from ._common import LearnResult
from .data import (
    Example,
    build_examples,
    clear_examples,
    dev_rigged_models,
    family,
    procedural_example,
    reference_example,
    rigged_example,
)
from .discrete import (
    DiscreteSettings,
    Hyper,
    Pool,
    evaluate_discrete,
    fit_weights,
    learn_discrete,
    loss_augmentation,
    margin_loss,
    site_distances,
    structured_loss,
    summarize,
)
from .refine_weights import (
    RefineEval,
    RefineSettings,
    clear_starts,
    evaluate_refine,
    learn_refine,
    refine_loss,
    refine_start,
)
from .run import (
    compare,
    discrete_settings,
    format_comparison,
    format_curve,
    initial_weights,
    load_config,
    refine_params,
    refine_settings,
    run_learn,
    weights_toml,
)

__all__ = [
    "DISCRETE_NAMES", "REFINE_NAMES", "LearnResult", "Example", "build_examples", "procedural_example",
    "reference_example", "rigged_example", "dev_rigged_models", "family", "clear_cache",
    "DiscreteSettings", "Pool", "Hyper",
    "margin_loss", "fit_weights", "structured_loss", "loss_augmentation", "site_distances",
    "learn_discrete", "evaluate_discrete", "summarize", "RefineSettings", "RefineEval", "refine_start",
    "refine_loss", "learn_refine", "evaluate_refine", "load_config", "discrete_settings",
    "refine_settings", "refine_params", "initial_weights", "weights_toml", "format_curve",
    "format_comparison", "compare", "run_learn",
]


def clear_cache() -> None:
    """Forget the cached examples (discretizations) and refinement starts of this process."""
    clear_examples()
    clear_starts()
