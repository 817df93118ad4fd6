"""Embedding refinement: Pinocchio's four continuous penalties, smoothed, minimised with optimistix.

The energy of the full skeleton's joints ``m`` (J, 3) (normalized units) against the template joints
``s`` (J, 3) is a sum over the bones i = 1..J-1 (bone i joins joint i to ``p = parents[i]``)::

    E = w_S * surface + w_L * length + w_O * orientation + w_A * symmetry

with the released code's forms (pinocchio-notes §1.9):

* **surface** (mean over 10 samples ``x = m_i (1 - f) + m_p f``, f = k/10, k = 0..9, the parent
  end excluded): ``v = min(medDist(x), 0.001 + max(0, 0.05 - depth(x)))``, counted as ``v^2`` only
  when ``v > 0.003`` (the dead zone). ``medDist`` is the distance to the nearest raw medial sample,
  ``depth = -sdf``.
* **length**: ``max(0.5, (1e-4 + |s_i - s_p|^2) / (1e-4 + distSq))`` with the projected squared
  length ``distSq = max(-10, (m_i - m_p).(s_i - s_p))^2 / |s_i - s_p|^2``.
* **orientation**: ``(0.3 + theta / 2)^3``, times 10 when ``cos theta < 0``, theta the angle between
  ``m_i - m_p`` and ``s_i - s_p`` (skipped when distSq <= 1e-16; theta = 0 when cos >= 1 - 1e-8).
* **symmetry** (bones with ``symmetric[i] = j != -1``): ``max(1.05, distSq / (0.001 + sSq),
  sSq / (0.001 + distSq))`` with sSq the unprojected squared length of bone j.

``smooth=False`` (every temperature 0) evaluates exactly these forms: at the original's discrete
embeddings it reproduces the first logged ``E =`` of ``X_log.txt`` to all printed digits (27.2883 for
test.obj, 30.7193 cheb, 34.9674 Model1, with rigjax's own field and medial samples).

**Smoothing.** The kinks that stall a gradient method are replaced by smooth versions with
temperatures from ``[refine]`` (a temperature of 0 gives the original hard form back exactly):
``max``/``min`` by log-sum-exp (``tau_distance`` on distances, ``tau_ratio`` on the ratio floors), the
dead-zone step by a logistic gate (``tau_gate``), the angle near 0 by
``atan2(sqrt(|a x b|^2 + tau_angle^2 |a|^2 |b|^2), a.b)`` and the x10 switch by
``1 + 9 sigmoid(-cos / tau_flip)``; the orientation term is not skipped for a bone exactly
perpendicular to its template (only for a zero-length one): the skip is an isolated well a gradient
method falls into, and a planar discrete embedding (test.obj: z = 0.5 everywhere) starts in it for
both feet. How far the smoothed value can be from the hard one (proofs in :func:`smoothing_bound`,
which evaluates the bound at given joints; tested at random configurations):

* a smooth max/min of n terms is within ``tau log n`` of the hard one, so ``|v' - v| <= tau_distance
  log 2``, the length term is within ``[0, tau_ratio log 2]`` and the symmetry term within
  ``[0, tau_ratio log 3]`` of the original, per bone;
* ``|theta' - theta| <= tau_angle``, so the angle cube moves by at most
  ``1.5 (0.3 + (theta + tau_angle)/2)^2 tau_angle``;
* the two steps are discontinuities, so no uniform bound below the jump exists: the gate differs by
  ``sigmoid(-|v - a| / tau_gate)`` (relative to ``v^2``), the switch by ``9 sigmoid(-|cos| / tau_flip)``
  (relative to the cube), i.e. exponentially little away from the switching point.

Measured with the defaults at the refined joints of the dev meshes: bound 0.28-0.75 (2-5 % of E,
mostly the dead-zone gate of samples near v = 0.003), actual ``|E_smooth - E_hard|`` 0.0002-0.065.

**Nearest medial sample.** Brute force over all M (6k-33k) samples for the 170 bone samples costs
15-50 ms per energy and gradient on this CPU (f64; 7-15 ms in f32), too slow inside a solver. Instead
candidate sets are built by bisection on counts (a top-k over M is ~8x slower on CPU): a pool of at
most ``candidates`` samples nearest to each bone segment, then, per group of consecutive bone
samples, at most ``group_candidates`` of the pool nearest to the group's segment (energy and
gradient 0.5 ms instead of 1.1 ms for the bone pools alone). A sample is *certified* when the
found distance cannot be beaten by a missing medial sample (see :func:`_certified`); rounds
(candidates at the current joints, then a solve) repeat until every sample is certified or
``max_rounds``. The hard nearest-point ``min`` is kept in the energy (its kinks are concave, minima
do not sit on them), but the first round is a **continuation** with a soft-min at ``tau_medial``:
the nearest-point distance to the noisy medial cloud has many shallow local minima. Without it the
final energy depended on the solver's path (spread over 5 objective scalings 0.24-0.64 on test and
Model1/2/8) and ended above the energy at the original's refined joints on 2 of 10 dev meshes; with
it the spread is 0.007-0.27 and every run ends below.

**Solver.** optimistix LBFGS (history 30) with the Cauchy termination of ``rtol``/``atol``
(``[refine]``). Measured on the 10 dev meshes (``benchmarks/bench_refine.py --solvers lbfgs bfgs
nonlinear_cg``, after compilation, this 2-core machine): LBFGS median 0.13 s and 93-305 steps;
BFGS 0.68 s, 1000-2000 steps (its unscaled identity start takes dozens of steps to learn the 1e4
curvature of the surface term); NonlinearCG 0.39 s, 660-1420 steps. Final energies differ by
less than 0.3 between the three (none systematically lower); LBFGS is the fastest by 3-5x.

**Differentiation.** ``refine_joints`` ends with a last solve from the rounds' minimiser with the
certified candidates, tight ``final_rtol``/``final_atol`` and ``ImplicitAdjoint``: ``jax.grad`` of any
loss on the refined joints with respect to the weights and the template goes through the implicit
function theorem (the rounds are under ``stop_gradient``; the gradient with respect to the start
joints is zero by design). It is only locally valid: the argmin can switch between local minima.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._cache import exported_call
from ._x64 import float64
from .errors import RefinementError
from .geometry import next_pow2, point_segment_distance_jax
from .params import RefineParams, default_options

#: Coordinate of the padding medial samples (far from the unit cube: never the nearest).
FAR = 1.0e3


# ---------------------------------------------------------------------------------------------------
# configuration and topology (static, hashable)


def _config(params: RefineParams | None) -> RefineParams:
    """``params`` or the packaged ``[refine]``. The frozen :class:`RefineParams` is hashable, so it
    is the static configuration of the jitted solves (one compile per distinct value)."""
    if params is None:
        return default_options().refine
    if not isinstance(params, RefineParams):
        raise TypeError(
            f"params must be a rigjax.params.RefineParams (e.g. dataclasses.replace("
            f"default_options().refine, max_steps=50)), got {type(params).__name__}"
        )
    return params


def _hard(cfg: RefineParams) -> RefineParams:
    """The same constants with every temperature 0: the original's hard forms."""
    zero = dict.fromkeys(("tau_distance", "tau_gate", "tau_ratio", "tau_angle", "tau_flip"), 0.0)
    return dataclasses.replace(cfg, **zero)


@dataclass(frozen=True)
class Topology:
    """Static skeleton topology: ``parents`` (J,) with -1 at the root, ``symmetric`` (J,) (-1 = none)."""

    parents: tuple[int, ...]
    symmetric: tuple[int, ...]

    @property
    def bones(self) -> tuple[int, ...]:
        """Child joint of each bone (bone b joins ``bones[b]`` to its parent)."""
        return tuple(i for i, p in enumerate(self.parents) if p >= 0)

    def arrays(self):
        child = np.array(self.bones, dtype=np.int64)
        parent = np.array([self.parents[i] for i in self.bones], dtype=np.int64)
        bone_of = {c: b for b, c in enumerate(self.bones)}
        sym_b = [b for b, c in enumerate(self.bones) if self.symmetric[c] >= 0]
        mirror = [bone_of[self.symmetric[self.bones[b]]] for b in sym_b]
        return child, parent, np.array(sym_b, dtype=np.int64), np.array(mirror, dtype=np.int64)


def topology(parents, symmetric) -> Topology:
    parents = tuple(int(p) for p in parents)
    symmetric = tuple(int(s) for s in symmetric)
    if len(parents) != len(symmetric):
        raise ValueError("parents and symmetric must have one entry per joint")
    for i, p in enumerate(parents):
        if (p < 0) != (i == 0) or p >= i and i > 0:
            raise ValueError("parents must list the root first (-1) and each parent before its child")
        s = symmetric[i]
        if s >= 0 and (s == i or parents[s] < 0):
            raise ValueError(f"joint {i}: symmetric partner {s} must be another non-root joint")
    return Topology(parents, symmetric)


# ---------------------------------------------------------------------------------------------------
# smooth primitives (tau = 0: the exact hard form; tau is a static Python float)


def _smax(a, b, tau: float):
    """max(a, b) <= smax <= max(a, b) + tau log 2."""
    if tau == 0.0:
        return jnp.maximum(a, b)
    return tau * jnp.logaddexp(a / tau, b / tau)


def _smax3(a, b, c, tau: float):
    """max(a, b, c) <= smax3 <= max + tau log 3."""
    if tau == 0.0:
        return jnp.maximum(jnp.maximum(a, b), c)
    return tau * jax.nn.logsumexp(jnp.stack([a, b, c]) / tau, axis=0)


def _smin(a, b, tau: float):
    """min(a, b) - tau log 2 <= smin <= min(a, b)."""
    return -_smax(-a, -b, tau)


def _step(x, tau: float):
    """Heaviside(x > 0), or the logistic sigmoid(x / tau)."""
    if tau == 0.0:
        return (x > 0).astype(x.dtype)
    return jax.nn.sigmoid(x / tau)


def _sample_fractions(cfg: RefineParams) -> jax.Array:
    return jnp.arange(cfg.samples_per_bone, dtype=jnp.float64) / cfg.samples_per_bone


def _bone_samples(joints, child, parent, cfg: RefineParams):
    """(J, 3) joints -> (B, S, 3) samples ``m_child (1 - f) + m_parent f``, f = k/S, k = 0..S-1."""
    f = _sample_fractions(cfg)[None, :, None]
    return joints[child][:, None, :] * (1.0 - f) + joints[parent][:, None, :] * f


# ---------------------------------------------------------------------------------------------------
# the four penalties


def _pieces(joints, template, field, med_d2, topo: Topology, cfg: RefineParams):
    """Per-bone penalty pieces, from the squared nearest-medial distances ``med_d2`` (B, S).

    Returns a dict of per-bone arrays: ``surface`` (B,), ``length`` (B,), ``angle`` (B,),
    ``sym`` (P,) (one per symmetric bone) and the intermediates the bound needs.
    """
    child, parent, sym_b, mirror = topo.arrays()
    td, tg, tr, ta, tf = cfg.tau_distance, cfg.tau_gate, cfg.tau_ratio, cfg.tau_angle, cfg.tau_flip
    x = _bone_samples(joints, child, parent, cfg)
    depth = -field.sdf(x)
    md = jnp.sqrt(med_d2 + 1e-30)
    cap = cfg.medial_cap + _smax(jnp.zeros_like(depth), cfg.depth_offset - depth, td)
    v = _smin(md, cap, td)
    surface = jnp.mean(_step(v - cfg.dead_zone, tg) * v**2, axis=1)

    a = joints[child] - joints[parent]  # embedded bone vectors (B, 3)
    s = template[child] - template[parent]
    opt_sq = jnp.sum(s**2, axis=1)
    dot = jnp.sum(a * s, axis=1)
    dist_sq = jnp.maximum(cfg.length_clamp, dot) ** 2 / opt_sq
    ratio = (cfg.length_eps + opt_sq) / (cfg.length_eps + dist_sq)
    length = _smax(jnp.full_like(ratio, cfg.length_floor), ratio, tr)

    # angle via atan2 (no infinite derivative at 0). The original skips bones with distSq <= 1e-16: a
    # bone exactly perpendicular to its template then pays no angle penalty, an isolated well that a
    # gradient method falls into (a planar discrete embedding starts in it: the feet); the smooth
    # energy skips only zero-length bones.
    if ta == 0.0:
        live = dist_sq > 1e-16
    else:
        live = jnp.sum(a**2, axis=1) * opt_sq > 1e-30
    a_safe = jnp.where(live[:, None], a, s)
    cross2 = jnp.sum(jnp.cross(a_safe, s) ** 2, axis=1)
    dot_safe = jnp.sum(a_safe * s, axis=1)
    norms2 = jnp.sum(a_safe**2, axis=1) * opt_sq
    y = cross2 + (ta**2) * norms2
    y = jnp.sqrt(jnp.where(y > 0, y, 1.0)) * (y > 0)
    theta = jnp.arctan2(y, dot_safe)
    cosang = dot_safe / jnp.sqrt(norms2)
    if ta == 0.0:
        theta = jnp.where(cosang >= 1.0 - 1e-8, 0.0, theta)
    cube = (cfg.angle_offset + 0.5 * theta) ** 3
    flip = 1.0 + (cfg.angle_flip - 1.0) * _step(-cosang, tf)
    angle = jnp.where(live, flip * cube, 0.0)

    if len(sym_b):
        ds = dist_sq[sym_b]
        s_sq = jnp.sum(a[mirror] ** 2, axis=1)
        sym = _smax3(
            jnp.full_like(ds, cfg.sym_floor), ds / (cfg.sym_eps + s_sq), s_sq / (cfg.sym_eps + ds), tr
        )
    else:
        sym = jnp.zeros((0,), dtype=joints.dtype)
    return {
        "surface": surface,
        "length": length,
        "angle": angle,
        "sym": sym,
        "v": v,
        "ratio": ratio,
        "theta": theta,
        "cos": cosang,
        "live": live,
        "depth": depth,
        "md": md,
        "cap": cap,
    }


def _basis(pieces) -> jax.Array:
    """(4,) unweighted totals: surface, length, orientation, symmetry."""
    return jnp.stack(
        [
            jnp.sum(pieces["surface"]),
            jnp.sum(pieces["length"]),
            jnp.sum(pieces["angle"]),
            jnp.sum(pieces["sym"]),
        ]
    )


# ---------------------------------------------------------------------------------------------------
# nearest medial samples: brute force (exact) and per-bone candidate sets


def _nearest_d2_brute(x, medial, chunk: int = 2048):
    """Squared distance from (..., 3) points to the nearest of (M, 3) medial samples, exact.

    A scan over chunks of the medial samples finds the argmin (no gradient); the distance to that
    sample is then recomputed, so the gradient is that of ``|x - p*|^2`` (exact almost everywhere).
    """
    shape = x.shape[:-1]
    xf = x.reshape(-1, 3)
    m = medial.shape[0]
    n_chunks = -(-m // chunk)
    pad = n_chunks * chunk - m
    med = jnp.concatenate([medial, jnp.full((pad, 3), FAR, medial.dtype)]) if pad else medial
    med = jax.lax.stop_gradient(med).reshape(n_chunks, chunk, 3)
    xs = jax.lax.stop_gradient(xf)
    x2 = jnp.sum(xs**2, axis=1)

    def body(carry, k):
        best, arg = carry
        p = med[k]
        d2 = x2[:, None] - 2.0 * xs @ p.T + jnp.sum(p**2, axis=1)[None, :]
        i = jnp.argmin(d2, axis=1)
        d = jnp.take_along_axis(d2, i[:, None], axis=1)[:, 0]
        better = d < best
        return (jnp.where(better, d, best), jnp.where(better, (k * chunk + i).astype(arg.dtype), arg)), None

    init = (jnp.full(xf.shape[0], jnp.inf), jnp.zeros(xf.shape[0], dtype=jnp.int32))
    (_, arg), _ = jax.lax.scan(body, init, jnp.arange(n_chunks))
    p = jnp.concatenate([medial, jnp.full((pad, 3), FAR, medial.dtype)])[arg] if pad else medial[arg]
    return jnp.sum((xf - p) ** 2, axis=1).reshape(shape)


def _segment_d2(p, a, b):
    """Squared distance of points p (M, 3) to the segments a-b (B, 3) -> (B, M) (matmul form)."""
    ab = b - a
    ab2 = jnp.maximum(jnp.sum(ab**2, axis=1), 1e-30)
    pa = p @ a.T  # (M, B)
    pab = p @ ab.T
    p2 = jnp.sum(p**2, axis=1)[:, None]
    a_ab = jnp.sum(a * ab, axis=1)
    t = jnp.clip((pab - a_ab) / ab2, 0.0, 1.0)
    # |p - a - t ab|^2 = |p|^2 - 2 p.a + |a|^2 - 2 t (p.ab - a.ab) + t^2 |ab|^2
    d2 = p2 - 2.0 * pa + jnp.sum(a**2, axis=1) - 2.0 * t * (pab - a_ab) + t**2 * ab2
    return jnp.maximum(d2, 0.0).T


class Candidates(eqx.Module):
    """Candidate medial samples of the bones' sample groups, and what certifies them.

    Each bone's S samples are split into G consecutive groups. ``points`` (B, G, Kg, 3) holds every
    medial sample nearer than ``radius_group`` (B, G) to the group's segment ``group_a``-``group_b``
    (B, G, 3) among the bone's pool, which holds every medial sample nearer than ``radius_bone`` (B,) to
    the bone's segment ``bone_a``-``bone_b`` (B, 3). Unused slots are far away (``FAR``).
    """

    points: jax.Array
    radius_bone: jax.Array
    radius_group: jax.Array
    bone_a: jax.Array
    bone_b: jax.Array
    group_a: jax.Array
    group_b: jax.Array


def _radius_select(d2, k: int, hi: float, iterations: int):
    """Per row of (R, N) squared distances: the largest r^2 in [0, hi] (bisection) with at most k
    entries below it, and the indices (R, k) of those entries with a mask of the used slots."""
    lo = jnp.zeros(d2.shape[0], d2.dtype)
    up = jnp.full(d2.shape[0], hi, d2.dtype)

    def body(_, c):
        lo, up = c
        mid = 0.5 * (lo + up)
        ok = jnp.sum(d2 < mid[:, None], axis=1) <= k
        return jnp.where(ok, mid, lo), jnp.where(ok, up, mid)

    lo, _ = jax.lax.fori_loop(0, iterations, body, (lo, up))
    inside = d2 < lo[:, None]
    # compact each row's selected columns into its first slots (a scatter: nonzero(size=k) per row)
    slot = jnp.where(inside, jnp.cumsum(inside, axis=1) - 1, k)
    rows = jnp.arange(d2.shape[0])[:, None]
    cols = jnp.broadcast_to(jnp.arange(d2.shape[1], dtype=jnp.int32)[None, :], d2.shape)
    idx = jnp.zeros((d2.shape[0], k), jnp.int32).at[rows, slot].set(cols, mode="drop")
    used = jnp.arange(k)[None, :] < jnp.sum(inside, axis=1)[:, None]
    return lo, idx, used


def _candidates(joints, medial, topo: Topology, cfg: RefineParams) -> Candidates:
    """Candidate sets at ``joints`` (M must exceed ``cfg.candidates``).

    Bisection on counts (a top-k over M ~ 8k-33k samples is ~8x slower on CPU): a pool of at most
    ``candidates`` samples per bone, then at most ``group_candidates`` of the pool per sample group.
    The radii are searched in [0, ``candidate_radius``].
    """
    child, parent, _, _ = topo.arrays()
    joints = jax.lax.stop_gradient(joints)
    medial = jax.lax.stop_gradient(medial)
    a, b = joints[child], joints[parent]
    hi = cfg.candidate_radius**2
    r2_bone, idx, used = _radius_select(_segment_d2(medial, a, b), cfg.candidates, hi, cfg.bisection_steps)
    pool = jnp.where(used[..., None], medial[idx], FAR)  # (B, Kp, 3)
    g = cfg.candidate_groups
    x = _bone_samples(joints, child, parent, cfg).reshape(a.shape[0], g, -1, 3)
    ga, gb = x[:, :, 0, :], x[:, :, -1, :]  # group segment: its first to its last sample
    d2g = jax.vmap(lambda p, s0, s1: _segment_d2(p, s0, s1))(pool, ga, gb)  # (B, G, Kp)
    nb = a.shape[0]
    r2_g, gidx, gused = _radius_select(d2g.reshape(nb * g, -1), cfg.group_candidates, hi, cfg.bisection_steps)
    gidx, gused = gidx.reshape(nb, g, -1), gused.reshape(nb, g, -1)
    pts = jnp.take_along_axis(pool[:, None, :, :], gidx[..., None], axis=2)
    pts = jnp.where(gused[..., None], pts, FAR)
    return Candidates(pts, jnp.sqrt(r2_bone), jnp.sqrt(r2_g).reshape(nb, g), a, b, ga, gb)


def _grouped(x, cand: Candidates):
    return x.reshape(x.shape[0], cand.points.shape[1], -1, 3)


def _nearest_d2_cand(x, cand: Candidates):
    """(B, S, 3) bone samples -> (B, S) squared distance to the nearest candidate of their group."""
    xg = _grouped(x, cand)  # (B, G, s, 3)
    pts = jax.lax.stop_gradient(cand.points)
    xs = jax.lax.stop_gradient(xg)
    d2 = (
        jnp.sum(xs**2, axis=3)[..., None]
        - 2.0 * jnp.einsum("bgsk,bgmk->bgsm", xs, pts)
        + jnp.sum(pts**2, axis=3)[:, :, None, :]
    )
    i = jnp.argmin(d2, axis=3)
    p = jnp.take_along_axis(pts, i[..., None], axis=2)  # (B, G, s, 3)
    return jnp.sum((xg - p) ** 2, axis=3).reshape(x.shape[:2])


def _soft_nearest_d2_cand(x, cand: Candidates, tau):
    """Soft-min ``-tau^2 log sum exp(-d^2 / tau^2)`` of the squared candidate distances (clamped at 0).

    Within ``[min d^2 - tau^2 log Kg, min d^2]``; it smooths the bumps of the nearest-point distance to
    a noisy point cloud. ``tau`` may be traced: the solver's objective uses ``tau_medial`` in the
    continuation round and ``TAU_HARD`` (a bias below 1e-17 in d^2: the hard nearest) after it. The
    reported and compared energies use :func:`_nearest_d2_cand`.
    """
    xg = _grouped(x, cand)
    pts = jax.lax.stop_gradient(cand.points)
    d2 = (
        jnp.sum(xg**2, axis=3)[..., None]
        - 2.0 * jnp.einsum("bgsk,bgmk->bgsm", xg, pts)
        + jnp.sum(pts**2, axis=3)[:, :, None, :]
    )
    m = jax.lax.stop_gradient(jnp.min(d2, axis=3, keepdims=True))
    soft = m[..., 0] - tau**2 * jnp.log(jnp.sum(jnp.exp(-(d2 - m) / tau**2), axis=3))
    return jnp.maximum(soft, 0.0).reshape(x.shape[:2])


#: Soft-min temperature of the rounds after the continuation: the hard nearest to ~1e-17 in d^2.
TAU_HARD = 1e-9


def _certified(joints, cand: Candidates, field, topo: Topology, cfg: RefineParams):
    """(B, S) bool: the candidate nearest distance equals the exact one.

    A medial sample p missing from a group's set is either outside the bone's pool, so
    ``|p - x| >= radius_bone - dist(x, bone segment)``, or outside the group's radius, so
    ``|p - x| >= radius_group - dist(x, group segment)``; with ``room`` the smaller bound, the found
    distance is exact when ``d_found <= room``. When ``cap' + 20 tau_distance <= room`` the missing
    samples cannot change ``v = smin(medDist, cap')`` either (by more than tau e^-20).
    """
    child, parent, _, _ = topo.arrays()
    x = _bone_samples(joints, child, parent, cfg)
    d_found = jnp.sqrt(_nearest_d2_cand(x, cand))
    room_b = cand.radius_bone[:, None] - point_segment_distance_jax(x, cand.bone_a, cand.bone_b)
    room_g = cand.radius_group[..., None] - point_segment_distance_jax(
        _grouped(x, cand), cand.group_a, cand.group_b
    )
    room = jnp.minimum(room_b, room_g.reshape(room_b.shape))
    depth = -field.sdf(x)
    cap = cfg.medial_cap + _smax(jnp.zeros_like(depth), cfg.depth_offset - depth, cfg.tau_distance)
    return (d_found <= room) | (cap + 20.0 * cfg.tau_distance <= room)


# ---------------------------------------------------------------------------------------------------
# energies


def _energy_cand(joints, template, weights, field, cand: Candidates, topo: Topology, cfg: RefineParams,
                 soft=None):  # fmt: skip
    """Weighted energy with the candidates' nearest medial distances (soft-min at temperature ``soft``,
    a traced scalar, unless None)."""
    child, parent, _, _ = topo.arrays()
    x = _bone_samples(joints, child, parent, cfg)
    d2 = _nearest_d2_cand(x, cand) if soft is None else _soft_nearest_d2_cand(x, cand, soft)
    return jnp.dot(weights, _basis(_pieces(joints, template, field, d2, topo, cfg)))


def _pieces_exact_nearest(joints, template, field, medial, topo: Topology, cfg: RefineParams):
    child, parent, _, _ = topo.arrays()
    x = _bone_samples(joints, child, parent, cfg)
    return _pieces(joints, template, field, _nearest_d2_brute(x, medial), topo, cfg)


@partial(jax.jit, static_argnames=("topo", "cfg"))
def _energy_terms_jit(joints, template, field, medial, topo, cfg):
    return _basis(_pieces_exact_nearest(joints, template, field, medial, topo, cfg))


def _weights_array(weights) -> jax.Array:
    w = default_options().weights.refine if weights is None else weights
    w = jnp.asarray(w, dtype=jnp.float64)
    if w.shape[-1:] != (4,):
        raise ValueError(f"refinement weights must have shape (4,), got {w.shape}")
    return w


@float64
def refinement_terms(
    joints, template, parents, symmetric, field, medial_points, *, params: RefineParams | None = None,
    smooth: bool = True,
) -> jax.Array:  # fmt: skip
    """The four unweighted refinement penalties, summed over bones.

    Parameters
    ----------
    joints : (J, 3) embedded joint positions (normalized units).
    template : (J, 3) template joint positions (normalized units; only differences matter).
    parents, symmetric : length-J int sequences (static topology, ``Skeleton.parents/.symmetric``).
    field : distance field pytree with a JAX ``.sdf(x (..., 3)) -> (...)`` (negative inside).
    medial_points : (M, 3) raw medial samples (the exact nearest is found by brute force).
    params : :class:`rigjax.params.RefineParams`, default ``default_options().refine``;
        ``smooth=False`` gives the original's hard forms (every temperature 0).

    Returns
    -------
    (4,) JAX array: surface, length, orientation, symmetry.
    """
    topo = topology(parents, symmetric)
    cfg = _config(params)
    if not smooth:
        cfg = _hard(cfg)
    return _energy_terms_jit(
        jnp.asarray(joints, jnp.float64), jnp.asarray(template, jnp.float64), field,
        jnp.asarray(medial_points, jnp.float64), topo, cfg,
    )  # fmt: skip


@float64
def refinement_energy(
    joints, template, parents, symmetric, field, medial_points, weights=None, *,
    params: RefineParams | None = None, smooth: bool = True,
) -> jax.Array:  # fmt: skip
    """The weighted refinement energy ``weights . refinement_terms(...)`` (scalar, JAX).

    ``weights`` (4,) defaults to ``default_options().weights.refine``. Differentiable
    in ``joints``, ``template`` and ``weights`` (and jit-able when called inside a traced function).
    """
    w = _weights_array(weights)
    return jnp.dot(w, refinement_terms(joints, template, parents, symmetric, field, medial_points,
                                       params=params, smooth=smooth))  # fmt: skip


@partial(jax.jit, static_argnames=("topo", "cfg"))
def _bound_jit(joints, template, weights, field, medial, topo, cfg):
    hard = _pieces_exact_nearest(joints, template, field, medial, topo, _hard(cfg))
    # surface: v' is within e = tau_distance log 2 of v (smin/smax each move by <= tau log 2, in
    # opposite directions); h(t) = gate(t - a) t^2 is nondecreasing for t >= 0, so the largest
    # deviation from the hard sample value lies at an end of [v - e, v + e].
    e = cfg.tau_distance * math.log(2.0)
    v = hard["v"]
    exact = (v > cfg.dead_zone) * v**2
    hi = v + e
    lo = jnp.maximum(v - e, 0.0)
    h_hi = _step(hi - cfg.dead_zone, cfg.tau_gate) * hi**2
    h_lo = _step(lo - cfg.dead_zone, cfg.tau_gate) * lo**2
    b_surf = jnp.sum(jnp.mean(jnp.maximum(jnp.abs(h_hi - exact), jnp.abs(h_lo - exact)), axis=1))
    # length / symmetry: a smooth max of n terms is within [0, tau log n].
    n_b = hard["length"].shape[0]
    b_len = n_b * cfg.tau_ratio * math.log(2.0)
    b_sym = hard["sym"].shape[0] * cfg.tau_ratio * math.log(3.0)
    # angle: |theta' - theta| <= tau_angle (d atan2 / dy = x / (x^2 + y^2), |.| <= 1 on and outside
    # the unit circle), so the cube moves by <= 1.5 (0.3 + (theta + tau)/2)^2 tau; the switch differs
    # by 9 sigmoid(-|cos| / tau_flip); theta = 0 for cos >= 1 - 1e-8 in the hard form adds
    # cube(theta_true) - cube(0).
    ta, tf = cfg.tau_angle, cfg.tau_flip
    cfg_true = dataclasses.replace(_hard(cfg), tau_angle=1e-300)  # theta without the hard zeroing near 0
    true = _pieces_exact_nearest(joints, template, field, medial, topo, cfg_true)
    th = true["theta"]
    c = true["cos"]
    g = (cfg.angle_offset + 0.5 * th) ** 3
    dg = 1.5 * (cfg.angle_offset + 0.5 * (th + ta)) ** 2 * ta
    flip_hard = 1.0 + (cfg.angle_flip - 1.0) * (c < 0)
    dflip = (cfg.angle_flip - 1.0) * (jax.nn.sigmoid(-jnp.abs(c) / tf) if tf > 0 else 0.0)
    flip_s = flip_hard + dflip
    zero_gap = jnp.where(c >= 1.0 - 1e-8, g - cfg.angle_offset**3, 0.0) * flip_hard
    b_live = flip_s * dg + dflip * (g + dg) + zero_gap
    # where the hard form skips the bone (distSq <= 1e-16) it is 0 and the smooth one at most
    # flip' * cube(theta + tau).
    b_skip = (1.0 + (cfg.angle_flip - 1.0) * _step(-c, tf)) * (g + dg)
    b_ang = jnp.sum(jnp.where(hard["live"], b_live, jnp.where(true["live"], b_skip, 0.0)))
    per_term = jnp.stack([b_surf, jnp.asarray(b_len, v.dtype), b_ang, jnp.asarray(b_sym, v.dtype)])
    return jnp.dot(jnp.abs(weights), per_term), per_term


@float64
def smoothing_bound(
    joints, template, parents, symmetric, field, medial_points, weights=None, *,
    params: RefineParams | None = None,
) -> tuple[float, np.ndarray]:
    """Upper bound on ``|E_smooth - E_hard|`` at these joints (same nearest medial samples).

    Returns ``(bound on the weighted energy, (4,) bounds per unweighted term)``. Away from the two
    switching points (``v`` near the dead zone 0.003, ``cos`` near 0) the bound is of the order of
    the temperatures; with the defaults, the human skeleton at refined joints of the dev meshes
    0.28-0.75 (mostly the gate of samples near the dead zone).
    """
    topo = topology(parents, symmetric)
    cfg = _config(params)
    total, per = _bound_jit(
        jnp.asarray(joints, jnp.float64), jnp.asarray(template, jnp.float64), _weights_array(weights),
        field, jnp.asarray(medial_points, jnp.float64), topo, cfg,
    )  # fmt: skip
    return float(total), np.asarray(per)


# ---------------------------------------------------------------------------------------------------
# the solve


def _solver(cfg: RefineParams, final: bool = False):
    rtol, atol = (cfg.final_rtol, cfg.final_atol) if final else (cfg.rtol, cfg.atol)
    name = cfg.solver.lower()
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "lbfgs":
        return optx.LBFGS(rtol=rtol, atol=atol, history_length=cfg.history_length)
    if name == "nonlinear_cg":
        return optx.NonlinearCG(rtol=rtol, atol=atol)
    raise ValueError(f"unknown refinement solver {cfg.solver!r} (bfgs, lbfgs, nonlinear_cg)")


def _objective(y, args, topo, cfg):
    template, weights, field, cand, tau = args
    return _energy_cand(y, template, weights, field, cand, topo, cfg, tau)


def _refine_core(joints0, template, weights, field, medial, topo: Topology, cfg: RefineParams,
                 differentiable: bool = True):  # fmt: skip
    """Traceable refinement of one skeleton. Returns (joints (J, 3), report dict of JAX scalars).

    1. Continuation (when ``tau_medial`` > 0): one solve with the soft-min nearest medial distance on
       the start's candidates. The nearest-point distance to the noisy medial cloud has many shallow
       local minima; smoothing them first made the final energies lower and far less sensitive to the
       solver's path (dev meshes: spread over 5 objective scalings 0.3 -> 0.05, all below the energy
       at the original's refined joints).
    2. Rounds: candidates at the current joints, a solve of the reported energy, until every bone
       sample's nearest medial distance is certified exact (or ``max_rounds``).
    3. With ``differentiable``, a last solve from the minimiser at ``final_rtol``/``final_atol`` with
       the implicit adjoint carries the gradient with respect to ``template`` and ``weights``.
    Everything before step 3 is under ``stop_gradient``.
    """
    solver = _solver(cfg)
    sg = jax.lax.stop_gradient
    fn = lambda y, args: _objective(y, args, topo, cfg)  # noqa: E731
    y0 = sg(joints0)
    t_sg, w_sg, f_sg, m_sg = sg(template), sg(weights), sg(field), sg(medial)
    soft = cfg.tau_medial > 0
    tau_hard = jnp.asarray(TAU_HARD, y0.dtype)
    tau_soft = jnp.asarray(cfg.tau_medial if soft else TAU_HARD, y0.dtype)

    def energies(y, cand):
        """(smooth, hard) energies with the candidates' nearest medial samples."""
        return jnp.stack([_energy_cand(y, t_sg, w_sg, f_sg, cand, topo, c) for c in (cfg, _hard(cfg))])

    def energies_brute(y):
        pieces = [_pieces_exact_nearest(y, t_sg, f_sg, m_sg, topo, c) for c in (cfg, _hard(cfg))]
        return jnp.stack([jnp.dot(w_sg, _basis(p)) for p in pieces])

    def cond(state):
        rounds, certified = state[2], state[3]
        return (rounds < cfg.max_rounds + int(soft)) & ~certified

    # The start's energies, exact: from the candidates when certified, else by brute force (once;
    # under vmap both branches run, so it stays out of the loop).
    cand0 = _candidates(y0, m_sg, topo, cfg)
    cert0 = jnp.all(_certified(y0, cand0, f_sg, topo, cfg))
    e_start = jax.lax.cond(cert0, lambda: energies(y0, cand0), lambda: energies_brute(y0))

    def body(state):
        y, cand_prev, rounds, _, steps, _ = state
        first = rounds == 0
        cand = jax.lax.cond(first, lambda: cand_prev, lambda: _candidates(y, m_sg, topo, cfg))
        continuation = soft & first
        tau = jnp.where(continuation, tau_soft, tau_hard)
        sol = optx.minimise(fn, solver, y, args=(t_sg, w_sg, f_sg, cand, tau), max_steps=cfg.max_steps,
                            throw=False)  # fmt: skip
        y1 = jnp.where(jnp.all(jnp.isfinite(sol.value)), sol.value, y)
        ok = jnp.all(_certified(y1, cand, f_sg, topo, cfg)) & ~continuation
        steps = steps + sol.stats["num_steps"]
        return (y1, cand, rounds + 1, ok, steps, sol.result._value)

    result0 = jnp.asarray(optx.RESULTS.successful._value)
    init = (y0, cand0, jnp.array(0), jnp.array(False), jnp.array(0), result0)
    y_f, cand, rounds, certified, steps, result = jax.lax.while_loop(cond, body, init)
    e0, e0_hard = e_start[0], e_start[1]
    rounds = rounds - int(soft)
    finite = jnp.all(jnp.isfinite(y_f))
    if differentiable:
        # From the minimiser, same candidates, implicit adjoint in the args (template, weights...).
        sol = optx.minimise(
            fn, _solver(cfg, final=True), sg(y_f), args=(template, weights, field, cand, tau_hard),
            max_steps=cfg.final_max_steps, throw=False, adjoint=optx.ImplicitAdjoint(),
        )  # fmt: skip
        finite = jnp.all(jnp.isfinite(sol.value))
        y_f = sol.value
        steps = steps + sol.stats["num_steps"]
        result = sol.result._value
        certified = certified & jnp.all(_certified(sg(y_f), cand, f_sg, topo, cfg))
    e_f, e_f_hard = energies(sg(y_f), cand)
    keep = finite & (e_f <= e0 + 1e-12 * (1.0 + jnp.abs(e0)))  # round-off at a minimum must not undo it
    out = jnp.where(keep, y_f, joints0)
    e_out_hard = jnp.where(keep, e_f_hard, e0_hard)
    report = {
        "result": result,
        "steps": steps,
        "rounds": rounds,
        "certified": certified,
        "certified_start": cert0,
        "energy_initial": e0,
        "energy_final": jnp.where(keep, e_f, e0),
        "hard_energy_initial": e0_hard,
        "hard_energy_final": e_out_hard,
        "returned_start": ~keep,
        "finite": finite,
    }
    return out, report


@partial(jax.jit, static_argnames=("topo", "cfg", "differentiable"))
def _refine_jit(joints0, template, weights, field, medial, topo, cfg, differentiable=True):
    return _refine_core(joints0, template, weights, field, medial, topo, cfg, differentiable)


@partial(jax.jit, static_argnames=("topo", "cfg", "differentiable"))
def _refine_batch_jit(joints0, template, weights, fields, medial, topo, cfg, differentiable=False):
    return jax.vmap(lambda j, f, m: _refine_core(j, template, weights, f, m, topo, cfg, differentiable))(
        joints0, fields, medial
    )


@float64
def pad_medial(medial_points, size: int | None = None, k: int | None = None) -> jax.Array:
    """(M, 3) medial samples padded with far points (never the nearest) to ``size`` rows.

    ``size`` defaults to the next power of two above M and the candidate count ``k`` (default the
    packaged ``[refine] candidates``), so one compile serves every mesh of the bucket.
    """
    m = np.asarray(medial_points, dtype=np.float64).reshape(-1, 3)
    kk = default_options().refine.candidates if k is None else k
    n = next_pow2(len(m), kk + 1) if size is None else int(size)
    if n < len(m) or n < kk + 1:
        raise ValueError(f"cannot pad {len(m)} medial samples to {n} (need > {kk})")
    return jnp.asarray(np.concatenate([m, np.full((n - len(m), 3), FAR)]))


def _pad_for(medial_points, cfg: RefineParams, size: int = 0) -> jax.Array:
    n = len(np.asarray(medial_points).reshape(-1, 3))
    size = max(next_pow2(n, cfg.candidates + 1), cfg.medial_bucket, size)
    return pad_medial(medial_points, size, cfg.candidates)


@float64
def refine_joints(
    joints0, template, parents, symmetric, field, medial_points, weights=None,
    params: RefineParams | None = None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Refine embedded joints, JAX-traceable (``jax.grad`` through it w.r.t. weights and template).

    Parameters
    ----------
    joints0 : (J, 3) start joints (normalized units), e.g. the discrete embedding.
    template : (J, 3) template joints (normalized units, ``Skeleton.scaled_positions``).
    parents, symmetric : static topology (length-J int sequences).
    field : distance-field pytree with ``.sdf`` (passed as an argument, never closed over).
    medial_points : (M, 3) raw medial samples, M > ``candidates`` (pad with :func:`pad_medial`).
    weights : (4,) (surface, length, orientation, symmetry), default ``default_options().weights.refine``.
    params : :class:`rigjax.params.RefineParams`, default ``default_options().refine`` (static:
        one compile per distinct value).

    Returns
    -------
    joints : (J, 3) refined joints; report : dict of JAX scalars (see :func:`refine_embedding`).
    """
    topo = topology(parents, symmetric)
    cfg = _config(params)
    return _refine_jit(jnp.asarray(joints0, jnp.float64), jnp.asarray(template, jnp.float64),
                       _weights_array(weights), field, jnp.asarray(medial_points, jnp.float64), topo, cfg,
                       differentiable=True)  # fmt: skip


def _report_to_python(rep: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in rep.items():
        a = np.asarray(v)
        if k == "result":
            out["status"] = _status_name(int(a))
            out[k] = int(a)
        elif a.dtype == bool:
            out[k] = bool(a)
        elif np.issubdtype(a.dtype, np.integer):
            out[k] = int(a)
        else:
            out[k] = float(a)
    return out


def _status_name(code: int) -> str:
    for name in ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence", "nonfinite"):
        if int(getattr(optx.RESULTS, name)._value) == code:
            return name
    return f"result_{code}"


def _skeleton_arrays(skeleton):
    return np.asarray(skeleton.scaled_positions, dtype=np.float64), skeleton.parents, skeleton.symmetric


@float64
def refine_embedding(
    joints0, skeleton, field, medial_points, weights=None, params: RefineParams | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """Refine a discrete embedding of ``skeleton`` (the released code's continuous stage).

    Parameters
    ----------
    joints0 : (J, 3) full-skeleton joints in normalized units (``Embedding.joints``).
    skeleton : :class:`rigjax.Skeleton` (template ``scaled_positions``, ``parents``, ``symmetric``).
    field : distance-field pytree with a JAX ``.sdf`` (:class:`rigjax.field.DistanceField`).
    medial_points : (M, 3) all raw medial samples (padded here to a power-of-two bucket).
    weights : (4,) refinement weights, default ``default_options().weights.refine``.
    params : :class:`rigjax.params.RefineParams` (temperatures, candidates, solver, tolerances...),
        default ``default_options().refine``.

    Returns
    -------
    joints : (J, 3) numpy float64, refined.
    report : dict: ``status`` (optx.RESULTS name of the last solve) and ``result`` (its code),
        ``steps`` (solver steps over all rounds), ``rounds``, ``certified`` (every nearest-medial
        distance exact at the start and the end), ``energy_initial``/``energy_final`` (the minimised
        smooth energy; final <= initial always: a worse end returns the start, ``returned_start``),
        ``hard_energy_initial``/``hard_energy_final`` (the original's hard forms, same nearest samples).

    Raises
    ------
    RefinementError : when the solver's joints are not finite.
    """
    template, parents, symmetric = _skeleton_arrays(skeleton)
    joints0 = np.asarray(joints0, dtype=np.float64)
    if joints0.shape != template.shape:
        raise ValueError(f"joints0 must have shape {template.shape}, got {joints0.shape}")
    if not np.all(np.isfinite(joints0)):
        raise RefinementError(f"refinement of {skeleton.name!r}: the start joints are not finite")
    cfg = _config(params)
    # Through a jax.export kept on disk when the cache is on (rigjax._cache): a new process does
    # not trace or lower the solver (about 1 s), and the result is the same computation.
    out, rep = exported_call(
        "refine", _refine_jit,
        (jnp.asarray(joints0), jnp.asarray(template), _weights_array(weights), field,
         _pad_for(medial_points, cfg)),
        {"topo": topology(parents, symmetric), "cfg": cfg, "differentiable": False},
    )  # fmt: skip
    rep = _report_to_python(rep)
    out = np.asarray(out)
    if not rep["finite"] or not np.all(np.isfinite(out)) or not math.isfinite(rep["energy_final"]):
        raise RefinementError(f"refinement of {skeleton.name!r} produced non-finite joints")
    return out, rep


def _pad_leaf(x, n: int):
    x = jnp.asarray(x)
    if x.ndim == 0 or x.shape[0] == n:
        return x
    pad = [(0, n - x.shape[0])] + [(0, 0)] * (x.ndim - 1)
    fill = -1 if jnp.issubdtype(x.dtype, jnp.integer) else 0
    return jnp.pad(x, pad, constant_values=fill)


@float64
def stack_fields(fields):
    """Stack distance-field pytrees of one structure, padding differing leaves along axis 0.

    Valid for fields whose rows past the real ones are never reached (``DistanceField``: padding
    nodes are unreachable); integer leaves are padded with -1, floats with 0.
    """
    leaves = [jax.tree_util.tree_flatten(f) for f in fields]
    treedef = leaves[0][1]
    if any(t != treedef for _, t in leaves):
        raise ValueError("fields must share one pytree structure (same type and static depth)")
    cols = list(zip(*[lv for lv, _ in leaves]))
    out = []
    for col in cols:
        shapes = {np.shape(c) for c in col}
        if len(shapes) > 1:
            n = max(np.shape(c)[0] for c in col)
            col = [_pad_leaf(c, n) for c in col]
        out.append(jnp.stack([jnp.asarray(c) for c in col]))
    return jax.tree_util.tree_unflatten(treedef, out)


@float64
def refine_batch(
    joints0, skeleton, fields, medial_points, weights=None, params: RefineParams | None = None
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Refine several meshes' embeddings of one skeleton in one vmapped call.

    Parameters
    ----------
    joints0 : (N, J, 3) start joints, or a list of N (J, 3).
    skeleton : the common :class:`rigjax.Skeleton`.
    fields : list of N field pytrees (padded to common sizes by :func:`stack_fields`), or one stacked.
    medial_points : list of N (M_n, 3) medial samples (padded with far points to a common bucket).
    weights, params : as :func:`refine_embedding` (weights shared by the batch).

    Returns
    -------
    joints : (N, J, 3) numpy; reports : list of N report dicts. Raises RefinementError when any
    result is non-finite.
    """
    template, parents, symmetric = _skeleton_arrays(skeleton)
    topo = topology(parents, symmetric)
    cfg = _config(params)
    j0 = jnp.asarray(np.stack([np.asarray(j, np.float64) for j in joints0]))
    n = max(len(np.asarray(m).reshape(-1, 3)) for m in medial_points)
    size = max(next_pow2(n, cfg.candidates + 1), cfg.medial_bucket)
    med = jnp.stack([pad_medial(m, size, cfg.candidates) for m in medial_points])
    stacked = fields if not isinstance(fields, list | tuple) else stack_fields(fields)
    out, rep = _refine_batch_jit(j0, jnp.asarray(template), _weights_array(weights), stacked, med, topo, cfg)
    out = np.asarray(out)
    reps = [_report_to_python({k: v[i] for k, v in rep.items()}) for i in range(out.shape[0])]
    bad = [i for i, r in enumerate(reps) if not r["finite"] or not math.isfinite(r["energy_final"])]
    if bad or not np.all(np.isfinite(out)):
        raise RefinementError(f"refinement produced non-finite joints for batch member(s) {bad}")
    return out, reps
