"""Skeleton templates (TOML, validated) and the reduced skeleton of Pinocchio (degree-2 joints removed).

A template joint position is in *template units* (Pinocchio's [-1, 1] convention); multiplied by
``Skeleton.scale`` (0.35 for the built-ins, as makeJoint's 0.5 times DemoUI's 0.7) it is in the
normalized mesh units of the pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._config import packaged, read_toml
from .errors import ConfigError, SkeletonError
from .params import SkeletonParams, default_options

BUILTIN_SKELETONS = ("human", "quadruped", "horse", "centaur")
_ALIASES = {"quad": "quadruped"}


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A skeleton template: the full joint tree with Pinocchio's joint attributes.

    Attributes
    ----------
    name : str
    names : tuple of J str, joint names; index 0 is the root.
    parents : tuple of J int, parent index (``-1`` for the root); parents precede children.
    positions : (J, 3) float64 array, template coordinates.
    symmetric : tuple of J int, for the later joint of each symmetric pair the index of the
        earlier one (Pinocchio's ``fSym``), else ``-1``.
    feet, fat : tuple of J bool.
    scale : float, template units -> normalized mesh units.
    """

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: np.ndarray
    symmetric: tuple[int, ...]
    feet: tuple[bool, ...]
    fat: tuple[bool, ...]
    scale: float = 0.35

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def scaled_positions(self) -> np.ndarray:
        """(J, 3) joint positions in normalized mesh units (relative placement only matters)."""
        return self.positions * self.scale

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise SkeletonError(f"skeleton {self.name!r} has no joint named {name!r}") from None

    def children(self, j: int) -> list[int]:
        return [i for i, p in enumerate(self.parents) if p == j]


def skeleton_from_dict(
    data: dict[str, Any], source: str = "<dict>", params: SkeletonParams | None = None
) -> Skeleton:
    """Build and validate a :class:`Skeleton` from the TOML layout of ``configs/skeletons``.

    A template without ``scale`` gets ``params.default_scale`` (``params`` default
    ``default_options().skeleton``). Raises :class:`SkeletonError` naming ``source`` and the problem.
    """

    def fail(msg: str):
        raise SkeletonError(f"{source}: {msg}")

    joints = data.get("joints")
    if not isinstance(joints, list) or not joints:
        fail("needs a non-empty 'joints' list")
    if len(joints) < 2:
        fail("a template needs at least 2 joints (one bone)")
    names: list[str] = []
    parent_names: list[str | None] = []
    positions = []
    for k, j in enumerate(joints):
        if not isinstance(j, dict) or not isinstance(j.get("name"), str) or not j["name"]:
            fail(f"joint #{k} needs a 'name' string")
        n = j["name"]
        if n in names:
            fail(f"duplicate joint name {n!r}")
        pos = j.get("position")
        if not isinstance(pos, list) or len(pos) != 3:
            fail(f"joint {n!r}: 'position' must be a list of 3 numbers")
        try:
            p = [float(x) for x in pos]
        except (TypeError, ValueError):
            fail(f"joint {n!r}: 'position' must be a list of 3 numbers")
        if not all(math.isfinite(x) for x in p):
            fail(f"joint {n!r}: position {pos} is not finite")
        par = j.get("parent")
        if par in ("", "-", -1, "-1"):
            par = None
        if par is not None and not isinstance(par, str):
            fail(f"joint {n!r}: 'parent' must be a joint name")
        names.append(n)
        parent_names.append(par)
        positions.append(p)

    roots = [n for n, p in zip(names, parent_names) if p is None]
    if not roots:
        fail("no root joint (one joint must have no parent)")
    if len(roots) > 1:
        fail(f"two roots: {roots[0]!r} and {roots[1]!r} (exactly one joint may have no parent)")
    for n, p in zip(names, parent_names):
        if p is not None and p not in names:
            fail(f"joint {n!r}: unknown parent {p!r}")
        if p == n:
            fail(f"joint {n!r} is its own parent (cycle)")
    # Cycle detection: walking up from any joint must reach the root within J steps.
    pmap = dict(zip(names, parent_names))
    for n in names:
        seen, cur = set(), n
        while cur is not None:
            if cur in seen:
                fail(f"cycle in the joint tree through {cur!r}")
            seen.add(cur)
            cur = pmap[cur]
    if parent_names[0] is not None:
        fail(f"the root {roots[0]!r} must be the first joint")
    idx = {n: i for i, n in enumerate(names)}
    parents = [-1 if p is None else idx[p] for p in parent_names]
    for i, p in enumerate(parents):
        if p >= i:
            fail(f"joint {names[i]!r}: its parent {names[p]!r} must be listed before it")

    if all(p == positions[0] for p in positions):
        fail("all joints are at one position (a template needs bones of some length)")

    symmetric = [-1] * len(names)
    paired: set[str] = set()
    for pair in data.get("symmetric", []):
        if not isinstance(pair, list) or len(pair) != 2 or not all(isinstance(x, str) for x in pair):
            fail(f"symmetric entry {pair!r} must be a pair of joint names")
        a, b = pair
        for x in (a, b):
            if x not in idx:
                fail(f"symmetric pair {pair}: no joint named {x!r}")
            if x in paired:
                fail(f"joint {x!r} is in two symmetric pairs")
        if a == b:
            fail(f"symmetric pair {pair}: a joint cannot be its own partner")
        paired.update((a, b))
        lo, hi = sorted((idx[a], idx[b]))
        symmetric[hi] = lo

    def flags(key: str) -> tuple[bool, ...]:
        vals = data.get(key, [])
        if not isinstance(vals, list):
            fail(f"'{key}' must be a list of joint names")
        for x in vals:
            if x not in idx:
                fail(f"'{key}' names {x!r}, which is not a joint")
        return tuple(n in vals for n in names)

    if "scale" in data:
        scale = data["scale"]
    else:
        scale = (default_options().skeleton if params is None else params).default_scale
    if not isinstance(scale, int | float) or not math.isfinite(scale) or scale <= 0:
        fail(f"'scale' must be a positive number, got {scale!r}")
    return Skeleton(
        name=str(data.get("name", Path(source).stem)),
        names=tuple(names),
        parents=tuple(parents),
        positions=np.asarray(positions, dtype=np.float64),
        symmetric=tuple(symmetric),
        feet=flags("feet"),
        fat=flags("fat"),
        scale=float(scale),
    )


def load_skeleton(spec: str | Path | Skeleton = "human", params: SkeletonParams | None = None) -> Skeleton:
    """A built-in template by name (human, quadruped, horse, centaur) or a TOML file path.

    ``params`` (SkeletonParams, default ``default_options().skeleton``) gives the scale of a
    template that has none. A :class:`Skeleton` is returned as it is (if it has a bone).
    """
    if isinstance(spec, Skeleton):
        if spec.n_joints < 2:
            raise SkeletonError(f"skeleton {spec.name!r}: a template needs at least 2 joints (one bone)")
        return spec
    s = str(spec)
    s = _ALIASES.get(s, s)
    if s in BUILTIN_SKELETONS:
        path = packaged("skeletons", f"{s}.toml")
    else:
        path = Path(s)
        if not path.suffix:
            raise SkeletonError(
                f"unknown skeleton {s!r}: use one of {', '.join(BUILTIN_SKELETONS)} or a .toml file"
            )
    try:
        data = read_toml(path)
    except ConfigError as e:
        raise SkeletonError(str(e)) from None
    return skeleton_from_dict(data, source=str(path), params=params)


@dataclass(frozen=True, eq=False)
class ReducedSkeleton:
    """Pinocchio's compressed skeleton: the full tree with degree-2 joints removed (root kept).

    Attributes
    ----------
    full : Skeleton
    c_to_f : tuple of C int, full index of each reduced joint (``cfMap``).
    f_to_c : tuple of J int, reduced index of each full joint or ``-1`` if removed (``fcMap``).
    c_parent : tuple of C int, reduced parent (``cPrev``), ``-1`` for the root.
    c_sym : tuple of C int, reduced symmetric partner (``cSym``) or ``-1``.
    c_feet, c_fat : tuple of C bool.
    c_length : (C,) float64, sum of full bone lengths along each chain (normalized units).
    fraction : (J,) float64, full bone length / its chain length (``fcFraction``); -1 at the root.
    chains : tuple of C tuples, for each reduced joint the full joints from it up to (not
        including) its reduced parent, child first. Empty for the root.
    c_positions : (C, 3) float64, reduced joint template positions in normalized units.
    """

    full: Skeleton
    c_to_f: tuple[int, ...]
    f_to_c: tuple[int, ...]
    c_parent: tuple[int, ...]
    c_sym: tuple[int, ...]
    c_feet: tuple[bool, ...]
    c_fat: tuple[bool, ...]
    c_length: np.ndarray
    fraction: np.ndarray
    chains: tuple[tuple[int, ...], ...] = field(default=())
    c_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_joints(self) -> int:
        return len(self.c_to_f)

    @property
    def is_leaf(self) -> tuple[bool, ...]:
        """Reduced joints of degree one (no reduced children, not the root)."""
        has_child = set(p for p in self.c_parent if p >= 0)
        return tuple(c != 0 and c not in has_child for c in range(self.n_joints))


def reduce_skeleton(skel: Skeleton) -> ReducedSkeleton:
    """Remove the joints of degree two (except the root), as ``Skeleton::initCompressed``."""
    J = skel.n_joints
    degree = [0] * J
    for i, p in enumerate(skel.parents):
        if p >= 0:
            degree[i] += 1
            degree[p] += 1
    keep = [i == 0 or degree[i] != 2 for i in range(J)]
    c_to_f = [i for i in range(J) if keep[i]]
    f_to_c = [-1] * J
    for c, f in enumerate(c_to_f):
        f_to_c[f] = c
    pos = skel.scaled_positions
    bone_len = np.zeros(J)
    for i, p in enumerate(skel.parents):
        if p >= 0:
            bone_len[i] = np.linalg.norm(pos[i] - pos[p])
    c_parent, chains, c_length = [], [], []
    chain_of = [-1] * J
    for c, f in enumerate(c_to_f):
        chain = []
        cur = f
        if f != 0:
            while True:
                chain.append(cur)
                cur = skel.parents[cur]
                if keep[cur]:
                    break
            c_parent.append(f_to_c[cur])
        else:
            c_parent.append(-1)
        for j in chain:
            chain_of[j] = c
        chains.append(tuple(chain))
        c_length.append(sum(bone_len[j] for j in chain))
    fraction = np.full(J, -1.0)
    for j in range(1, J):
        L = c_length[chain_of[j]]
        fraction[j] = bone_len[j] / L if L > 0 else 0.0
    c_sym = []
    for f in c_to_f:
        s = skel.symmetric[f]
        c_sym.append(f_to_c[s] if s >= 0 else -1)
    return ReducedSkeleton(
        full=skel,
        c_to_f=tuple(c_to_f),
        f_to_c=tuple(f_to_c),
        c_parent=tuple(c_parent),
        c_sym=tuple(c_sym),
        c_feet=tuple(skel.feet[f] for f in c_to_f),
        c_fat=tuple(skel.fat[f] for f in c_to_f),
        c_length=np.asarray(c_length, dtype=np.float64),
        fraction=fraction,
        chains=tuple(chains),
        c_positions=pos[c_to_f],
    )
