"""float64 for rigjax's own computations without touching the user's JAX configuration.

``jax.enable_x64`` is a thread-local context manager: inside it arrays default to float64 and
``jit`` traces (and caches) float64 programs; outside it the user's setting applies. Every public
function that computes with JAX is wrapped with :func:`float64`. A user who differentiates
through rigjax with ``jax.grad`` should do it inside ``with jax.enable_x64(True):`` too.
"""

from __future__ import annotations

import functools

import jax


def float64(fn):
    """Decorator: run ``fn`` with ``jax.enable_x64(True)``."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with jax.enable_x64(True):
            return fn(*args, **kwargs)

    return wrapper
