"""What the two learners share: their result, the optax optimizers, progress bars."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
import optax
from tqdm import tqdm

from ..errors import ConfigError

OPTIMIZERS = {"adam": optax.adam, "sgd": optax.sgd, "adamw": optax.adamw}


def optimizer(name: str, learning_rate) -> optax.GradientTransformation:
    """An optax optimizer by name (``adam`` | ``sgd`` | ``adamw``); ConfigError otherwise."""
    if name not in OPTIMIZERS:
        raise ConfigError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {name!r}")
    return OPTIMIZERS[name](learning_rate)


def progress(seq, enabled: bool, **kw):
    """``seq`` wrapped in a tqdm bar on stderr when ``enabled``."""
    return tqdm(seq, file=sys.stderr, leave=False, **kw) if enabled else seq


@dataclass
class LearnResult:
    """What a learner returns.

    Attributes
    ----------
    what : ``"discrete"`` or ``"refine"``. weights : (9,) or (4,) the learned weights.
    initial : the start weights. curve : one dict per iteration (see
    :func:`rigjax.learn.learn_discrete`, :func:`rigjax.learn.learn_refine`). examples : names used;
    excluded : {name: reason}. seconds : wall time. extra : learner-specific (``selected``
    iteration; discrete: ``pool`` the final working sets, ``loss_initial`` / ``loss_final`` on them).
    """

    what: str
    weights: np.ndarray
    initial: np.ndarray
    curve: list[dict]
    examples: list[str]
    excluded: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)
