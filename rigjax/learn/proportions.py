"""``rigjax learn rest``: learn the template's rest pose and proportions through the refinement.

The refinement pulls each bone towards the template's bone (the length and orientation terms), so the
template's rest joints decide where along the medial axis the spine, the knees and the elbows settle.
This module learns offsets ``D`` (J, 3) of the template joints (template units; a joint and its
mirror share one offset, x mirrored; the root stays) so that the *refined* joints land where the
dev artists put theirs:

    minimise  mean_c CD-J2J(refine_c(T + D), artist_c) + ridge * ||D||^2 / ||T||^2_rms

``refine_c`` is :func:`rigjax.refine.refine_joints`, whose last solve carries the implicit adjoint:
``jax.jacfwd`` through it gives the exact derivative of the refined joints with respect to ``D``
(the implicit function theorem at the found minimum; tested against finite differences). The argmin
is only piecewise smooth (the candidate rounds can switch it between local minima), so the fit is a
Gauss-Newton loop: linearise every training rig at the current ``D`` (:func:`linearise`), solve the
linearised problem inside a trust radius (:func:`fit_offsets`, optimistix BFGS), re-refine for real,
and keep a step only when the real training loss went down.

The discrete embedding is not re-run: it uses the template's own proportions (its penalties are
discrete and carry no gradient); only the refinement sees the learned rest pose.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._x64 import float64
from ..errors import ConfigError, EmbeddingError, RigError
from ..evaluate import shared_root
from ..mesh import mesh_from_arrays
from ..params import Options, default_options
from ..pipeline import as_mesh
from ..placement import chamfer_percent, mirror_map, pad_joint_sets
from ..refine import _config, _pad_for, refine_joints
from ..search import discrete_embed
from ..skeleton import Skeleton, load_skeleton, reduce_skeleton
from ..spheres import discretize
from ._common import progress as progress_bar
from .data import _rigged_corpus_name, dev_ground_truth, dev_rigged_models, family, is_right_rig

__all__ = ["RestCase", "RestSettings", "rest_case", "build_rest_cases", "refined", "is_right",
           "offsets_matrix", "rest_positions", "linearise", "fit_offsets", "learn_rest", "case_loss"]


@dataclass(frozen=True)
class RestSettings:
    """``ridge``: weight of the offsets' squared norm, relative to the template's mean squared joint
    distance from the root; ``trust``: the largest offset of one Gauss-Newton step, as a fraction of
    the template's height; ``iterations``: Gauss-Newton steps; ``tolerance``: % of L for "right"."""

    ridge: float = 1.0
    trust: float = 0.05
    iterations: int = 3
    tolerance: float = 10.0
    max_steps: int = 300


@dataclass(frozen=True, eq=False)
class RestCase:
    """One character with what the refinement needs: its discrete embedding ``joints0`` (J, 3,
    normalized units of the upright mesh), distance field, padded medial samples, the affine map
    ``x @ A + b`` from normalized units to the character's own frame (rotation ``R``, normalization
    ``scale``), and the target: the artist's joints ``artist_joints`` (G, 3) in that frame and the
    size ``size`` (CD-J2J is in % of it); ``gt`` (a dev ground truth, optional) for the "right" rule."""

    model: str
    skeleton: Skeleton
    joints0: np.ndarray
    field: Any
    medial: jax.Array
    A: np.ndarray
    b: np.ndarray
    R: np.ndarray
    scale: float
    artist_joints: np.ndarray
    size: float
    gt: Any = None

    @property
    def family(self) -> str:
        return family(self.model)

    def to_artist(self, joints) -> np.ndarray:
        """(J, 3) normalized joints in the artist's frame (input units)."""
        return np.asarray(joints) @ self.A + self.b


@float64
def rest_case(mesh, skeleton: str | Skeleton, artist_joints, size: float, *, rotation=None,
              options: Options | None = None, model: str = "", gt=None) -> RestCase:
    """A :class:`RestCase` of any character: ``mesh`` (a path, a Mesh or ``(vertices, faces)``),
    ``artist_joints`` (G, 3) in the mesh's frame, ``rotation`` (3, 3) turning the mesh upright
    (``V @ R.T``, default identity). Runs the discretization and the exact discrete embedding."""
    opts = default_options() if options is None else options
    R = np.eye(3) if rotation is None else np.asarray(rotation, np.float64)
    m = as_mesh(mesh, opts.normalize)
    work = mesh_from_arrays(m.input_vertices @ R.T, m.faces, source=m.source, params=opts.normalize)
    disc = discretize(work, field=opts.field, medial=opts.medial, spheres=opts.spheres)
    skel = skeleton if isinstance(skeleton, Skeleton) else load_skeleton(skeleton, params=opts.skeleton)
    emb = discrete_embed(disc.graph, reduce_skeleton(skel), np.asarray(opts.weights.discrete),
                         params=opts.embedding)
    # work.to_input(x) = (x - 0.5) / s + c, then back to the mesh's own frame by R (rows).
    A = R / work.scale
    b = (work.centre - 0.5 / work.scale) @ R
    return RestCase(model or str(m.source), skel, np.asarray(emb.joints, np.float64), disc.field,
                    _pad_for(disc.medial.centres, _config(opts.refine)), A, b, R, float(work.scale),
                    np.asarray(artist_joints, np.float64), float(size), gt)


def _rest_case(model: str, root: Path, opts: Options) -> RestCase:
    gt = dev_ground_truth(model, root)
    return rest_case(gt.mesh_path, gt.template, gt.joints, float(gt.L), rotation=gt.input_rotation,
                     options=opts, model=model, gt=gt)


def build_rest_cases(models: list[str] | None = None, *, shared: str | Path | None = None,
                     options: Options | None = None, progress: bool = True) -> list[RestCase]:
    """The :class:`RestCase` of each dev artist model (default all of them) that embeds, in this
    process (the distance fields stay in memory: about 10-60 MB each)."""
    opts = default_options() if options is None else options
    models = dev_rigged_models() if models is None else list(models)
    for m in models:
        _rigged_corpus_name(m)  # refuse test models before anything runs
    root = shared_root(shared, dev_fallback=True)
    cases = []
    for m in progress_bar(models, progress, desc="rest cases", unit="mesh"):
        try:
            cases.append(_rest_case(m, root, opts))
        except (RigError, EmbeddingError) as e:
            if progress:
                print(f"[rigjax] rest: {m} does not embed ({str(e).splitlines()[0]}); left out",
                      file=sys.stderr)
    return cases


def offsets_matrix(skeleton: Skeleton) -> np.ndarray:
    """(J * 3, P) the map from the shared free offsets (P = 3 x the joints that are neither the root
    nor the later of a symmetric pair) to every joint's offset; a mirror's x is negated."""
    rows, mirror = mirror_map(skeleton.symmetric)
    free = [j for j in rows if j != 0]
    M = np.zeros((skeleton.n_joints * 3, 3 * len(free)))
    for j in range(1, skeleton.n_joints):
        k = free.index(mirror[j])
        sign = -1.0 if mirror[j] != j else 1.0
        M[3 * j + 0, 3 * k + 0] = sign
        M[3 * j + 1, 3 * k + 1] = 1.0
        M[3 * j + 2, 3 * k + 2] = 1.0
    return M


@float64
def rest_positions(skeleton: Skeleton, theta) -> jnp.ndarray:
    """(J, 3) the template's joints (template units) with the shared offsets ``theta`` (P,)."""
    M = jnp.asarray(offsets_matrix(skeleton))
    return jnp.asarray(skeleton.positions) + (M @ jnp.asarray(theta)).reshape(-1, 3)


def _refine(case: RestCase, positions, options: Options):
    skel = case.skeleton
    return refine_joints(case.joints0, positions * skel.scale, skel.parents, skel.symmetric, case.field,
                         case.medial, np.asarray(options.weights.refine), options.refine)[0]


@float64
def refined(case: RestCase, theta, options: Options | None = None) -> np.ndarray:
    """(J, 3) the case's refined joints (normalized) with the rest offsets ``theta``."""
    opts = default_options() if options is None else options
    return np.asarray(_refine(case, rest_positions(case.skeleton, theta), opts))


@float64
def linearise(case: RestCase, theta, options: Options | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The refined joints at ``theta`` in the artist's frame (J, 3) and their Jacobian (J, 3, P) with
    respect to ``theta``, by forward-mode through the refinement's implicit adjoint."""
    opts = default_options() if options is None else options
    A = jnp.asarray(case.A)

    def f(t):
        return _refine(case, rest_positions(case.skeleton, t), opts) @ A + jnp.asarray(case.b)

    t = jnp.asarray(theta, jnp.float64)
    return np.asarray(f(t)), np.asarray(jax.jacfwd(f)(t))


@float64
def case_loss(case: RestCase, joints_artist) -> float:
    """CD-J2J (% of the size) of joints in the artist's frame against the artist's joints."""
    G = case.artist_joints
    return float(chamfer_percent(jnp.asarray(joints_artist), jnp.asarray(G), jnp.ones(len(G), bool),
                                 case.size))


def _prior_scale(skeleton: Skeleton) -> float:
    P = np.asarray(skeleton.positions, np.float64)
    return float(np.mean(np.sum((P - P[0]) ** 2, axis=1)))


@float64
def fit_offsets(lins: list[tuple[RestCase, np.ndarray, np.ndarray]], theta, settings: RestSettings
                ) -> np.ndarray:
    """One Gauss-Newton step: minimise the mean CD-J2J of the linearised refined joints
    ``X0 + Jac @ (t - theta)`` plus the ridge, with ``|t - theta|_inf <= trust * height``.

    ``lins``: (case, X0 (J, 3) artist frame, Jac (J, 3, P)) per training rig, one template.
    """
    skel = lins[0][0].skeleton
    AJ, mG = pad_joint_sets([c.artist_joints for c, _, _ in lins])
    X0 = jnp.asarray(np.stack([x for _, x, _ in lins]))
    Jc = jnp.asarray(np.stack([j for _, _, j in lins]))
    sizes = jnp.asarray([c.size for c, _, _ in lins])
    AJ, mG = jnp.asarray(AJ), jnp.asarray(mG)
    P = np.asarray(skel.positions, np.float64)
    radius = settings.trust * float(P[:, 1].max() - P[:, 1].min())
    base = jnp.asarray(theta, jnp.float64)
    prior = settings.ridge / _prior_scale(skel)
    loss_all = jax.vmap(chamfer_percent)

    def objective(u, _):
        step = radius * jnp.tanh(u)  # inside the trust box, smoothly
        X = X0 + jnp.einsum("njcp,p->njc", Jc, step)
        t = base + step
        return jnp.mean(loss_all(X, AJ, mG, sizes)) + prior * jnp.sum(t**2)

    sol = optx.minimise(objective, optx.BFGS(rtol=1e-7, atol=1e-9), jnp.zeros_like(base),
                        max_steps=settings.max_steps, throw=False)
    return np.asarray(base + radius * jnp.tanh(sol.value))


@float64
def learn_rest(cases: list[RestCase], template: str, settings: RestSettings | None = None,
               options: Options | None = None, progress: bool = False,
               start: tuple[np.ndarray, list] | None = None) -> tuple[np.ndarray, dict]:
    """Shared rest offsets (P,) of ``template`` from its right ``cases``, and a report: ``loss`` per
    accepted iterate (the real mean CD-J2J of the training rigs refined at it), ``models``.

    ``start``: (theta, linearisations at it) to reuse (the first linearisation is the costly part
    when many folds share it).
    """
    s = RestSettings() if settings is None else settings
    opts = default_options() if options is None else options
    train = [c for c in cases if c.skeleton.name == template]
    if not train:
        raise ConfigError(f"learn rest: no dev rig of template {template!r} to learn from")
    skel = train[0].skeleton
    P = offsets_matrix(skel).shape[1]
    theta = np.zeros(P)
    if start is not None:
        theta, lins = start[0], [lin for lin in start[1] if lin[0] in train]
    else:
        lins = [(c, *linearise(c, theta, opts)) for c in train]
    lins = [lin for lin in lins if is_right(lin[0], lin[1], s.tolerance)]  # wrong rigs say nothing
    train = [c for c, _, _ in lins]
    if not train:
        raise ConfigError(f"learn rest: no right dev rig of template {template!r} to learn from")
    loss = float(np.mean([case_loss(c, x) for c, x, _ in lins]))
    history = [loss]
    t0 = time.perf_counter()
    for it in range(s.iterations):
        cand = fit_offsets(lins, theta, s)
        new = [(c, *linearise(c, cand, opts)) for c in train]
        new_loss = float(np.mean([case_loss(c, x) for c, x, _ in new]))
        if progress:
            print(f"learn rest {template}: step {it + 1}: training CD-J2J {loss:.3f} -> {new_loss:.3f}"
                  f" ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        if new_loss >= loss:
            break
        theta, lins, loss = cand, new, new_loss
        history.append(loss)
    return theta, {"loss": history, "models": [c.model for c in train], "right_rule": s.tolerance}


def is_right(case: RestCase, joints_artist, tolerance: float) -> bool:
    """Every end joint within ``tolerance`` % of L of the artist's (always, without a ground truth)."""
    if case.gt is None:
        return True
    return is_right_rig(np.asarray(joints_artist), case.skeleton, case.gt, tolerance)
