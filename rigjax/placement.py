"""Learned joint placement: where artists put each joint, relative to where the refinement leaves it.

Pinocchio's refinement leaves every joint near the medial axis at the template's proportions: the
head at the centre of the head, the hands at the ends of the arms, the spine on the body's axis.
Artists put the head at the skull base, the hand at the wrist, the spine towards the back. A
*placement* moves each joint ``j`` of a refined rig by a combination of five directions of the rig
itself (:data:`BASIS_NAMES`)::

    p'_j = p_j + sum_k c_jk b_jk
    b_j0 = p_j - p_parent            (along the incoming bone; 0 at the root)
    b_j1 = mean(p_child) - p_j       (along the outgoing bones; 0 at a leaf)
    b_j2, b_j3, b_j4 = d_j * (up, forward, outward)

with ``d_j`` the joint's depth inside the mesh (distance to the surface) and ``outward`` the
character's side axis pointing away from the midline (0 for midline joints). The coefficients
``c`` (J, 5) of a template are learned from artist rigs (:func:`fit_placement`: CD-J2J to the
artist's joints plus the distance to each mapped artist joint, by BFGS); symmetric joints share
theirs (``outward`` mirrors). Every direction turns with the character and scales with it,
so one table serves any size and orientation. The packaged tables are ``configs/placement/<template>.toml``
(``benchmarks/bench_placement.py`` fits and validates them on dev).

The refined joints do not depend on ``c`` (the placement acts after the refinement), so learning
needs gradients through :func:`place_joints` only, not through the refinement's solve; it is
written in ``jax.numpy``, so gradients also flow through it to the refined joints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._config import packaged, read_toml
from ._x64 import float64
from .errors import ConfigError
from .skeleton import Skeleton

__all__ = [
    "BASIS_NAMES", "PlacementExample", "placement_basis", "apply_placement", "place_joints", "place_inside",
    "placement_loss", "fit_placement", "load_placement", "placement_table", "side_signs", "chamfer_percent",
    "mirror_map", "pad_joint_sets", "load_rest",
]

#: The five placement directions, in coefficient order.
BASIS_NAMES = ("bone_in", "bone_out", "up", "forward", "outward")
K = len(BASIS_NAMES)


def side_signs(skeleton: Skeleton) -> np.ndarray:
    """(J,) the side of each template joint: sign of its template x (-1, 0 or +1)."""
    x = np.asarray(skeleton.positions, dtype=np.float64)[:, 0]
    return np.where(np.abs(x) < 1e-9, 0.0, np.sign(x))


def placement_basis(joints, parents: Sequence[int], depth, axes, side) -> jnp.ndarray:
    """The placement directions of each joint.

    Parameters
    ----------
    joints : (J, 3) joint positions (any frame, any units).
    parents : J parent indices (-1 at the root), static.
    depth : (J,) each joint's distance inside the surface, same units (clipped at 0).
    axes : (3, 3) rows: the template's +x (side), up and forward axes in the joints' frame (unit).
    side : (J,) -1 / 0 / +1, the template side of each joint (:func:`side_signs`).

    Returns
    -------
    (J, 3, K) directions, K = 5 (:data:`BASIS_NAMES`).
    """
    P = jnp.asarray(joints)
    par = np.asarray(parents, dtype=np.int64)
    J = len(par)
    has_parent = jnp.asarray(par >= 0)[:, None]
    bone_in = jnp.where(has_parent, P - P[np.maximum(par, 0)], 0.0)
    counts = np.bincount(par[par >= 0], minlength=J).astype(np.float64)
    child_sum = jnp.zeros_like(P).at[par[par >= 0]].add(P[np.flatnonzero(par >= 0)])
    has_child = jnp.asarray(counts > 0)[:, None]
    bone_out = jnp.where(has_child, child_sum / np.maximum(counts, 1.0)[:, None] - P, 0.0)
    A = jnp.asarray(axes)
    d = jnp.clip(jnp.asarray(depth), 0.0, None)[:, None]
    s = jnp.asarray(side)[:, None]
    up, forward, outward = d * A[1], d * A[2], d * s * A[0]
    return jnp.stack([bone_in, bone_out, up, forward, outward], axis=-1)


def apply_placement(joints, basis, coefficients):
    """(J, 3) ``joints + basis @ coefficients``: joints (J, 3), basis (J, 3, K), coefficients (J, K)."""
    return joints + jnp.einsum("jck,jk->jc", basis, coefficients)


def place_joints(joints, parents: Sequence[int], depth, axes, side, coefficients) -> jnp.ndarray:
    """(J, 3) the placed joints ``joints + basis @ coefficients`` (see the module docstring).

    ``coefficients`` : (J, K). All arguments as in :func:`placement_basis`.
    """
    B = placement_basis(joints, parents, depth, axes, side)
    return apply_placement(jnp.asarray(joints), B, jnp.asarray(coefficients))


def place_inside(joints: np.ndarray, skeleton: Skeleton, coefficients: np.ndarray, signed_distance,
                 steps: int, leaves: bool = True) -> tuple[np.ndarray, dict]:
    """The placement of refined joints in the template's frame, kept inside the volume.

    Parameters
    ----------
    joints : (J, 3) refined joints, the template's frame (axes = identity). coefficients : (J, K).
    signed_distance : ``(N, 3) -> (N,)``, negative inside (e.g. ``DistanceField.value``).
    steps : a joint the placement puts outside has its offset halved up to this many times, then is
        left where it was. leaves : also move the leaf joints (else their rows count as 0).

    Returns
    -------
    (J, 3) placed joints and a report: ``depth`` (J,) of the refined joints, ``moved`` (J,) distances,
    ``pulled_inside`` (how many offsets were cut), in the joints' units.
    """
    depth = np.maximum(-np.asarray(signed_distance(joints)), 0.0)
    C = np.asarray(coefficients, dtype=np.float64)
    if not leaves:
        C = np.where(np.isin(np.arange(skeleton.n_joints), skeleton.parents)[:, None], C, 0.0)
    placed = place_joints(joints, skeleton.parents, depth, np.eye(3), side_signs(skeleton), C)
    delta = np.asarray(placed) - joints
    t = np.ones(len(joints))
    for step in range(steps + 1):
        outside = np.asarray(signed_distance(joints + t[:, None] * delta)) > 0
        if not outside.any():
            break
        t = np.where(outside, 0.0 if step == steps else 0.5 * t, t)  # the last round: not moved
    placed = joints + t[:, None] * delta
    return placed, {"depth": depth, "moved": np.linalg.norm(placed - joints, axis=1),
                    "pulled_inside": int((t < 1).sum())}


@dataclass(frozen=True)
class PlacementExample:
    """One rig to learn from: a refined rig and where the artist put its joints.

    joints : (J, 3) refined joints. basis : (J, 3, K) their :func:`placement_basis`.
    artist : (J, 3) the artist's joint mapped to each template joint (NaN rows: none).
    artist_joints : (G, 3) every compared artist joint (what CD-J2J compares against).
    size : the character's size ``L`` (distances are in % of it, so every character counts alike).
    """

    joints: np.ndarray
    basis: np.ndarray
    artist: np.ndarray
    artist_joints: np.ndarray
    size: float


def placement_loss(coefficients, joints, basis, artist, artist_mask, artist_joints, joints_mask, size,
                   mapped_weight: float):
    """The learning loss of one rig, in % of its size: CD-J2J of the placed joints against the artist's
    joints plus ``mapped_weight`` times the mean distance of each template joint to its mapped artist
    joint. Padded: ``artist_mask`` (J,) which rows of ``artist`` count, ``joints_mask`` (G,) which
    ``artist_joints`` are real. JAX, differentiable in ``coefficients`` (J, K)."""
    X = apply_placement(joints, basis, coefficients)
    mapped = jnp.sqrt(jnp.sum((X - artist) ** 2, axis=-1) + 1e-12)
    mapped = jnp.sum(jnp.where(artist_mask, mapped, 0.0)) / jnp.maximum(jnp.sum(artist_mask), 1)
    return chamfer_percent(X, artist_joints, joints_mask, size) + 100.0 * mapped_weight * mapped / size


def chamfer_percent(joints, artist_joints, joints_mask, size):
    """CD-J2J of ``joints`` (J, 3) against the real rows (``joints_mask`` (G,)) of ``artist_joints``
    (G, 3), in % of ``size``; JAX (the same value as :func:`rigjax.metrics.cd_j2j`)."""
    D = jnp.sqrt(jnp.sum((joints[:, None] - artist_joints[None]) ** 2, axis=-1) + 1e-12)
    D = jnp.where(joints_mask[None], D, jnp.inf)
    to_artist = D.min(axis=1).mean()
    from_artist = jnp.sum(jnp.where(joints_mask, D.min(axis=0), 0.0)) / jnp.sum(joints_mask)
    return 100.0 * 0.5 * (to_artist + from_artist) / size


def pad_joint_sets(sets: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(n, G, 3) the joint sets (G_i, 3) padded with zeros to the largest, and the (n, G) mask of
    the real rows (the ``joints_mask`` of :func:`chamfer_percent`)."""
    G = max(len(x) for x in sets)
    out, mask = np.zeros((len(sets), G, 3)), np.zeros((len(sets), G), bool)
    for i, x in enumerate(sets):
        out[i, : len(x)] = x
        mask[i, : len(x)] = True
    return out, mask


def mirror_map(symmetric: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The joints that carry their own learned row (the earlier of each symmetric pair and every
    unpaired joint), and for each joint the one whose row it shares (itself, or its mirror).
    ``symmetric``: :class:`~rigjax.skeleton.Skeleton`'s."""
    sym = np.asarray(symmetric, dtype=np.int64)
    owner = np.where(sym >= 0, sym, np.arange(len(sym)))
    return np.unique(owner), owner


@float64
def fit_placement(examples: Sequence[PlacementExample], symmetric: Sequence[int], *, ridge: float,
                  mapped_weight: float, max_steps: int = 500) -> tuple[np.ndarray, dict]:
    """Placement coefficients (J, K) for one template, learned from artist rigs.

    Minimises the mean :func:`placement_loss` over ``examples`` plus ``ridge * ||c||^2`` with
    optimistix BFGS; a joint and its mirror (``symmetric``, :class:`~rigjax.skeleton.Skeleton`'s)
    share one row. Directions that no example has (the root's incoming bone, a leaf's outgoing one,
    a midline joint's outward) get no gradient from the data, so the ridge keeps them 0.

    Returns the coefficients and a report (``loss_before``, ``loss_after``, ``steps``, ``result``).
    """
    if not examples:
        raise ConfigError("fit_placement: no examples")
    rows, owner = mirror_map(symmetric)
    shared = np.searchsorted(rows, owner)  # each joint's row
    n = len(examples)
    AJ, mG = pad_joint_sets([e.artist_joints for e in examples])
    A = np.stack([np.asarray(e.artist, np.float64) for e in examples])
    mA = np.all(np.isfinite(A), axis=-1)
    args = (jnp.asarray(np.stack([e.joints for e in examples])),
            jnp.asarray(np.stack([e.basis for e in examples])), jnp.asarray(np.nan_to_num(A)),
            jnp.asarray(mA), jnp.asarray(AJ), jnp.asarray(mG), jnp.asarray([float(e.size) for e in examples]))
    loss_all = jax.vmap(placement_loss, in_axes=(None, 0, 0, 0, 0, 0, 0, 0, None))

    def objective(theta, args):
        return jnp.mean(loss_all(theta[shared], *args, mapped_weight)) + ridge * jnp.sum(theta**2)

    theta0 = jnp.zeros((len(rows), K))
    sol = optx.minimise(objective, optx.BFGS(rtol=1e-7, atol=1e-9), theta0, args=args, max_steps=max_steps,
                        throw=False)
    C = np.asarray(sol.value)[shared]
    report = {"loss_before": float(objective(theta0, args)), "loss_after": float(objective(sol.value, args)),
              "steps": int(sol.stats["num_steps"]), "result": str(sol.result), "examples": n}
    return C, report


def placement_table(skeleton: Skeleton, coefficients: np.ndarray, note: str = "",
                    rest: np.ndarray | None = None) -> str:
    """The TOML text of a placement table for ``skeleton`` (``[joints] name = [K numbers]``), with the
    learned rest pose (``[rest] name = [dx, dy, dz]``, template units) when ``rest`` (J, 3) is given."""
    lines = [f"# Learned joint placement for the {skeleton.name!r} template (rigjax.placement).",
             *(f"# {line}" for line in note.splitlines()),
             f'template = "{skeleton.name}"', f"basis = {list(BASIS_NAMES)!r}".replace("'", '"'),
             "", "[joints]"]
    for name, row in zip(skeleton.names, np.asarray(coefficients), strict=True):
        lines.append(f"{name} = [{', '.join(f'{x:.5f}' for x in row)}]")
    if rest is not None:
        lines += ["", "[rest]  # offsets of the template's joints seen by the refinement (template units)"]
        for name, row in zip(skeleton.names, np.asarray(rest), strict=True):
            lines.append(f"{name} = [{', '.join(f'{x:.5f}' for x in row)}]")
    return "\n".join(lines) + "\n"


@cache
def _packaged_table(name: str) -> dict | None:
    path = packaged("placement", f"{name}.toml")
    return read_toml(path) if path.is_file() else None


def _table(skeleton: Skeleton, path) -> tuple[dict | None, str]:
    """The table of ``skeleton`` (``path``, else the packaged one; None when there is none or the
    packaged one is for other joints) and where it came from."""
    if path is None:
        data = _packaged_table(skeleton.name)
        where = str(packaged("placement", f"{skeleton.name}.toml"))
        if data is not None and set(data.get("joints", {})) != set(skeleton.names):
            return None, where
        return data, where
    return read_toml(path), str(path)


def load_rest(skeleton: Skeleton, path=None) -> np.ndarray | None:
    """(J, 3) the learned offsets of the template's joints (template units) that the refinement uses
    (:mod:`rigjax.learn.proportions`), from the table's ``[rest]``; None when it has none."""
    data, where = _table(skeleton, path)
    if data is None or "rest" not in data:
        return None
    rows = data["rest"]
    unknown = set(rows) - set(skeleton.names)
    if unknown:
        raise ConfigError(f"{where}: [rest] joints not in template {skeleton.name!r}: {sorted(unknown)}")
    D = np.zeros((skeleton.n_joints, 3))
    for j, name in enumerate(skeleton.names):
        if name in rows:
            row = rows[name]
            if not isinstance(row, list) or len(row) != 3 or not all(
                    isinstance(x, int | float) and np.isfinite(x) for x in row):
                raise ConfigError(f"{where}: [rest] {name} must be 3 finite numbers")
            D[j] = row
    return D


def load_placement(skeleton: Skeleton, path=None) -> np.ndarray | None:
    """(J, K) the placement coefficients of ``skeleton``: from ``path``, else the packaged
    ``configs/placement/<name>.toml``; None when there is none, or when the packaged table is for
    other joints (a template of one's own that reuses a built-in name).

    Raises :class:`ConfigError` naming the file when a given table does not match the template.
    """
    data, where = _table(skeleton, path)
    if data is None:
        return None
    if tuple(data.get("basis", ())) != BASIS_NAMES:
        raise ConfigError(f"{where}: basis must be {list(BASIS_NAMES)}")
    rows = data.get("joints", {})
    unknown = set(rows) - set(skeleton.names)
    if unknown:
        raise ConfigError(f"{where}: joints not in template {skeleton.name!r}: {sorted(unknown)}")
    C = np.zeros((skeleton.n_joints, K))
    for j, name in enumerate(skeleton.names):
        if name in rows:
            row = rows[name]
            if not isinstance(row, list) or len(row) != K or not all(
                    isinstance(x, int | float) and np.isfinite(x) for x in row):
                raise ConfigError(f"{where}: [joints] {name} must be {K} finite numbers")
            C[j] = row
    return C
