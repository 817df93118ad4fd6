"""Motions: Pinocchio's demo motion files and BVH, and retargeting them onto a rig's skeleton.

A file is read into a :class:`SourceMotion` (the motion on its own skeleton, in its own units and
axes); :func:`retarget` turns it into a :class:`Motion` for a rig (per-joint local rotations of
the rig's skeleton plus a root translation, the parameterisation of :mod:`rigjax.deform`).

Retargeting transfers *world* rotations. With ``C`` the rotation from the source's axes to the
rig's, ``W_k(t)`` source joint k's world rotation (identity in the source's zero pose, as in both
formats) and ``A_j`` a constant alignment, rig joint j mapped to source joint k gets the world
rotation ``D_j(t) = C W_k(t) C^T A_j``. ``A_j`` is the smallest rotation taking the rig's rest bone
below j onto the source's zero-pose segment below k (identity where j has zero or several
children); an optional reference pitch tilts the source segment first (the demo files' foot
segment ends at a toe marker and points ~25 degrees down when the foot is flat). Unmapped joints
turn with their parent. The rig keeps its bone lengths; the source's non-root translations are
ignored. The anchor joint (the rig's joint at the source root, e.g. ``hips``) follows the source
root's path scaled by the ratio of leg lengths, starting at its rest place; with ``ground`` the
clip is shifted vertically so its lowest joint over all frames is at the rig's lowest rest joint.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import MotionError
from .geometry import rotation_about_axis
from .params import MotionParams, default_options
from .skeleton import load_skeleton

__all__ = [
    "FILE_NAMES",
    "FILE_PREV",
    "BONE_CORRESP",
    "Motion",
    "SourceMotion",
    "read_pinocchio_motion",
    "read_bvh",
    "write_bvh",
    "retarget",
    "retarget_pinocchio",
    "load_motion",
    "rotation_between",
]

#: The demo files' 19-joint hierarchy (``DemoUI/motion.cpp``'s ``filePrev``).
FILE_PREV = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 9, 11, 12, 13, 9, 15, 16, 17)
#: Descriptive names for the 19 file joints (rigjax's; inferred from the offsets and ``BONE_CORRESP``).
FILE_NAMES = (
    "pelvis", "rhip", "rknee", "rankle", "rtoe", "lhip", "lknee", "lankle", "ltoe", "chest", "head",
    "rclavicle", "rshoulder", "relbow", "rwrist", "lclavicle", "lshoulder", "lelbow", "lwrist",
)  # fmt: skip
#: For each bone b of the human template (joint b+1 to its parent), the file joint whose frame it
#: follows (``motion.cpp``'s ``boneCorresp``).
BONE_CORRESP = (9, 0, 9, 0, 5, 6, 7, 0, 1, 2, 3, 15, 16, 17, 11, 12, 13)

_UP = 1  # the rig's up axis (y, as the templates)
# Joint coordinates beyond this (any unit) are refused: their squares, lengths and ratios overflow.
_MAX_COORD = 1e100


# --------------------------------------------------------------------------- data types


@dataclass(frozen=True, eq=False)
class SourceMotion:
    """A motion on its own skeleton, as read from a file (source units and axes).

    Attributes
    ----------
    names : K joint names. parents : K ints (-1 root, parents first).
    offsets : (K, 3) rest offset of each joint from its parent (the root's: its rest position).
    rotations : (T, K, 3, 3) local rotations; all identity is the rest (zero) pose.
    translations : (T, K, 3) local translations per frame (the root's: its world position).
    fps : frames per second. source : file name, for messages.
    end_site : K bools, BVH ``End Site`` pseudo-joints (no channels).
    axes : (3, 3) rotation from the source's axes to the rig's (y up, facing +z).
    unit : rig-template units per source unit (informative; retargeting scales by leg length).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    fps: float
    source: str = "<memory>"
    end_site: tuple[bool, ...] = ()
    axes: np.ndarray = None  # type: ignore[assignment]
    unit: float = 1.0

    def __post_init__(self):
        if not self.end_site:
            object.__setattr__(self, "end_site", (False,) * len(self.names))
        if self.axes is None:
            object.__setattr__(self, "axes", np.eye(3))

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise MotionError(f"{self.source}: no joint named {name!r}") from None

    def rest_positions(self) -> np.ndarray:
        """(K, 3) joint positions of the zero pose (source units and axes)."""
        p = np.zeros((len(self.names), 3))
        for k, q in enumerate(self.parents):
            p[k] = self.offsets[k] if q < 0 else p[q] + self.offsets[k]
        return p

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (T, K, 3, 3) and positions (T, K, 3), source units and axes."""
        return _fk_numpy(self.rotations, self.translations, self.parents)


@dataclass(frozen=True, eq=False)
class Motion:
    """A motion for a rig: per-frame local joint rotations and root translation (see :mod:`deform`).

    Attributes
    ----------
    names, parents : the rig's J joints. rest_joints : (J, 3) rest positions (rig units).
    rotations : (T, J, 3, 3) local rotation of each joint frame relative to its parent.
    root_translation : (T, 3) displacement of the root joint from its rest position.
    fps : frames per second. source : where it came from.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_joints: np.ndarray
    rotations: np.ndarray
    root_translation: np.ndarray
    fps: float
    source: str = "<memory>"

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def times(self) -> np.ndarray:
        """(T,) frame times in seconds, from 0."""
        return np.arange(self.n_frames) / float(self.fps)

    @property
    def duration(self) -> float:
        return self.n_frames / float(self.fps)

    def quaternions(self) -> np.ndarray:
        """(T, J, 4) local rotations as unit quaternions (x, y, z, w), sign-continuous over time."""
        q = Rotation.from_matrix(self.rotations.reshape(-1, 3, 3)).as_quat().reshape(self.n_frames, -1, 4)
        for t in range(1, len(q)):
            flip = np.sum(q[t] * q[t - 1], axis=-1) < 0
            q[t, flip] *= -1
        return q

    def joint_positions(self) -> np.ndarray:
        """(T, J, 3) posed joint positions (numpy forward kinematics)."""
        return self.world()[1]

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (T, J, 3, 3) and posed joint positions (T, J, 3)."""
        tr = np.broadcast_to(
            self.rest_joints - self.rest_joints[list(self.parents)], self.rotations.shape[:2] + (3,)
        )
        tr = tr.copy()
        tr[:, 0] = self.rest_joints[0] + self.root_translation
        return _fk_numpy(self.rotations, tr, self.parents)

    def slice(self, start: int = 0, stop: int | None = None, step: int = 1) -> Motion:
        """Frames ``start:stop:step`` (the fps is divided by ``step``)."""
        s = np.s_[start:stop:step]
        return replace(
            self, rotations=self.rotations[s], root_translation=self.root_translation[s], fps=self.fps / step
        )

    def to_source(self, end_sites: bool = False) -> SourceMotion:
        """This motion as a :class:`SourceMotion` on the rig's own skeleton (e.g. to write a BVH)."""
        off = self.rest_joints - self.rest_joints[list(self.parents)]
        off[0] = self.rest_joints[0]
        tr = np.repeat(off[None], self.n_frames, 0)
        tr[:, 0] = self.rest_joints[0] + self.root_translation
        leaf = [not any(p == j for p in self.parents) for j in range(len(self.names))]
        return SourceMotion(
            self.names, self.parents, off, self.rotations.copy(), tr, self.fps, self.source,
            tuple(bool(x and end_sites) for x in leaf),
        )  # fmt: skip


def _fk_numpy(rot: np.ndarray, trans: np.ndarray, parents: Sequence[int]):
    wr = np.empty_like(rot)
    wp = np.empty(rot.shape[:2] + (3,))
    for k, q in enumerate(parents):
        if q < 0:
            wr[:, k] = rot[:, k]
            wp[:, k] = trans[:, k]
        else:
            wr[:, k] = wr[:, q] @ rot[:, k]
            wp[:, k] = wp[:, q] + np.einsum("tij,tj->ti", wr[:, q], trans[:, k])
    return wr, wp


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` (3,) onto direction ``b`` (3,)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    c = float(np.dot(a, b))
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        return rotation_about_axis(perp, np.pi)
    return rotation_about_axis(axis, math.atan2(s, c))


# --------------------------------------------------------------------------- Pinocchio demo files


def read_pinocchio_motion(path: str | Path, params: MotionParams | None = None) -> SourceMotion:
    """Read a Pinocchio demo motion (``walk.txt`` ...).

    Each non-empty, non-``#`` line holds 114 numbers: for each of the 19 joints of
    :data:`FILE_PREV` an axis-angle vector (radians) of its local rotation and its local
    translation (the root's: world position). ``params`` (MotionParams, default
    ``default_options().motion``) gives the frame rate, unit and axes of the files.
    Raises :class:`MotionError` naming the file and line.
    """
    path = Path(path)
    params = default_options().motion if params is None else params
    text = _read_text(path, "a Pinocchio motion (.txt)")
    n = 6 * len(FILE_PREV)
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        words = s.split()
        if len(words) != n:
            raise MotionError(f"{path}:{lineno}: expected {n} numbers, found {len(words)}")
        try:
            row = np.array([float(w) for w in words])
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise MotionError(f"{path}:{lineno}: {bad!r} is not a number") from None
        if not np.all(np.isfinite(row)):
            raise MotionError(f"{path}:{lineno}: non-finite value")
        rows.append(row)
    if not rows:
        raise MotionError(f"{path}: no motion frames")
    data = np.stack(rows).reshape(len(rows), len(FILE_PREV), 2, 3)
    rot = Rotation.from_rotvec(data[:, :, 0].reshape(-1, 3)).as_matrix().reshape(len(rows), -1, 3, 3)
    trans = data[:, :, 1].copy()
    axes = rotation_about_axis(params.pinocchio_axis, float(params.pinocchio_angle))
    return _checked(SourceMotion(
        FILE_NAMES, FILE_PREV, trans[0].copy(), rot, trans, float(params.pinocchio_fps), str(path),
        axes=axes, unit=float(params.pinocchio_unit),
    ))  # fmt: skip


def _is_float(w: str) -> bool:
    try:
        float(w)
        return True
    except ValueError:
        return False


def _read_text(path: Path, what: str) -> str:
    """A motion file's text (UTF-8, an optional BOM); MotionError for unreadable, binary or empty files."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MotionError(f"{path}: cannot read ({e.strerror or e})") from None
    if not data.strip():
        raise MotionError(f"{path}: empty file, expected {what}")
    try:
        if b"\0" in data:
            raise UnicodeDecodeError("utf-8", data, data.index(b"\0"), data.index(b"\0") + 1, "NUL byte")
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise MotionError(f"{path}: a binary file (byte {e.start} is not text), expected {what}") from None


def _checked(src: SourceMotion) -> SourceMotion:
    """``src`` if its frame rate, rotations and posed joints are finite and bounded, else MotionError."""
    if not (math.isfinite(src.fps) and src.fps > 0):
        raise MotionError(f"{src.source}: frame rate {src.fps} is not a positive finite number")
    with np.errstate(all="ignore"):
        W, P = src.world()
        R = src.rest_positions()
        ok = np.all(np.isfinite(W)) and np.all(np.abs(P) < _MAX_COORD) and np.all(np.abs(R) < _MAX_COORD)
    if not ok:
        raise MotionError(f"{src.source}: values too large (joints beyond {_MAX_COORD:g} or overflowing)")
    return src


# --------------------------------------------------------------------------- BVH

_AXIS = {"x": 0, "y": 1, "z": 2}
_CHANNEL = re.compile(r"^([xyz])(position|rotation)$", re.IGNORECASE)


def _elementary(axis: int, deg: np.ndarray) -> np.ndarray:
    """(T,) degrees -> (T, 3, 3) rotations about coordinate ``axis``."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -s
    m[..., j, i] = s
    return m


class _Tokens:
    def __init__(self, lines: list[str], path: Path):
        self.toks = [(w, n) for n, line in enumerate(lines, 1) for w in line.split()]
        self.i = 0
        self.path = path

    def fail(self, msg: str, lineno: int | None = None):
        if lineno is None:
            lineno = self.toks[min(self.i, len(self.toks) - 1)][1] if self.toks else 0
        raise MotionError(f"{self.path}:{lineno}: {msg}")

    def next(self, what: str = "a token") -> tuple[str, int]:
        if self.i >= len(self.toks):
            self.fail(f"unexpected end of file, expected {what}")
        t = self.toks[self.i]
        self.i += 1
        return t

    def expect(self, word: str) -> int:
        w, n = self.next(repr(word))
        if w.upper() != word.upper():
            self.fail(f"expected {word!r}, found {w!r}", n)
        return n

    def number(self) -> float:
        w, n = self.next("a number")
        try:
            x = float(w)
        except ValueError:
            self.fail(f"{w!r} is not a number", n)
        if not math.isfinite(x):
            self.fail(f"non-finite value {w!r}", n)
        return x


def read_bvh(path: str | Path, axes: np.ndarray | None = None, unit: float = 1.0) -> SourceMotion:
    """Read a BVH file (HIERARCHY + MOTION).

    Rotation channels compose in the order listed (``Zrotation Xrotation Yrotation`` means
    ``R = Rz Rx Ry``), in degrees; position channels replace the matching offset components.
    ``End Site`` blocks become pseudo-joints named ``<parent>_end`` (``end_site`` True).
    ``axes`` (3, 3) maps the file's axes to the rig's (default identity: y up, facing +z).
    Raises :class:`MotionError` naming the file and line.
    """
    path = Path(path)
    lines = _read_text(path, "a BVH motion").splitlines()
    motion_line = next((n for n, s in enumerate(lines) if s.strip().upper().startswith("MOTION")), None)
    if motion_line is None:
        raise MotionError(f"{path}: no MOTION section")
    tk = _Tokens(lines[:motion_line], path)
    tk.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[tuple[int, int]]] = []  # (kind 0 pos / 1 rot, axis)
    end_site: list[bool] = []

    def joint(parent: int, is_end: bool, name: str):
        k = len(names)
        if name in names:
            tk.fail(f"duplicate joint name {name!r}")
        names.append(name)
        parents.append(parent)
        end_site.append(is_end)
        channels.append([])
        tk.expect("{")
        tk.expect("OFFSET")
        offsets.append([tk.number(), tk.number(), tk.number()])
        if is_end:
            tk.expect("}")
            return
        w, n = tk.next("CHANNELS")
        if w.upper() != "CHANNELS":
            tk.fail(f"expected 'CHANNELS', found {w!r}", n)
        w, n = tk.next("a channel count")
        if not (w.isascii() and w.isdigit()):
            tk.fail(f"channel count {w!r} is not an integer", n)
        for _ in range(int(w)):
            c, n = tk.next("a channel name")
            m = _CHANNEL.match(c)
            if not m:
                tk.fail(f"unknown channel {c!r}", n)
            channels[k].append((0 if m.group(2).lower() == "position" else 1, _AXIS[m.group(1).lower()]))
        while True:
            w, n = tk.next("JOINT, End Site or '}'")
            u = w.upper()
            if u == "}":
                return
            if u == "JOINT":
                joint(k, False, tk.next("a joint name")[0])
            elif u == "END":
                tk.expect("Site")
                joint(k, True, f"{name}_end")
            else:
                tk.fail(f"expected JOINT, End Site or '}}', found {w!r}", n)

    tk.expect("ROOT")
    try:
        joint(-1, False, tk.next("the root's name")[0])
    except RecursionError:
        raise MotionError(f"{path}: the joint hierarchy is nested too deeply") from None
    if tk.i < len(tk.toks):
        tk.fail(f"unexpected {tk.toks[tk.i][0]!r} after the hierarchy")

    # MOTION
    rest = [(n, s) for n, s in enumerate(lines[motion_line + 1 :], motion_line + 2) if s.strip()]
    if len(rest) < 2:
        raise MotionError(f"{path}:{motion_line + 1}: MOTION needs 'Frames:' and 'Frame Time:' lines")
    (n1, s1), (n2, s2) = rest[0], rest[1]
    m1 = re.match(r"^\s*Frames:\s*(\d{1,12})\s*$", s1, re.IGNORECASE)
    if not m1:
        raise MotionError(f"{path}:{n1}: expected 'Frames: <count>', found {s1.strip()!r}")
    m2 = re.match(r"^\s*Frame\s+Time:\s*(\S+)\s*$", s2, re.IGNORECASE)
    if not m2 or not _is_float(m2.group(1)) or not float(m2.group(1)) > 0:
        raise MotionError(f"{path}:{n2}: expected 'Frame Time: <seconds>', found {s2.strip()!r}")
    n_frames, dt = int(m1.group(1)), float(m2.group(1))
    n_ch = sum(len(c) for c in channels)
    frames = rest[2:]
    if len(frames) != n_frames:
        ln = frames[-1][0] if frames else n2
        raise MotionError(f"{path}:{ln}: 'Frames: {n_frames}' but {len(frames)} frame lines")
    if n_frames == 0:
        raise MotionError(f"{path}:{n1}: no frames")
    vals = np.empty((n_frames, n_ch))
    for t, (n, s) in enumerate(frames):
        words = s.split()
        if len(words) != n_ch:
            raise MotionError(f"{path}:{n}: expected {n_ch} channel values, found {len(words)}")
        try:
            vals[t] = [float(w) for w in words]
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise MotionError(f"{path}:{n}: {bad!r} is not a number") from None
        if not np.all(np.isfinite(vals[t])):
            raise MotionError(f"{path}:{n}: non-finite value")

    K = len(names)
    off = np.asarray(offsets, float)
    rot = np.broadcast_to(np.eye(3), (n_frames, K, 3, 3)).copy()
    trans = np.repeat(off[None], n_frames, 0)
    col = 0
    for k in range(K):
        for kind, axis in channels[k]:
            if kind == 0:
                trans[:, k, axis] = vals[:, col]
            else:
                rot[:, k] = rot[:, k] @ _elementary(axis, vals[:, col])
            col += 1
    return _checked(SourceMotion(
        tuple(names), tuple(parents), off, rot, trans, 1.0 / dt, str(path), tuple(end_site),
        axes=np.eye(3) if axes is None else np.asarray(axes, float), unit=unit,
    ))  # fmt: skip


def write_bvh(
    path: str | Path, motion: SourceMotion | Motion, order: str = "ZXY", precision: int = 6
) -> Path:
    """Write a BVH file: the root with 6 channels, other joints with 3 rotation channels in ``order``.

    End-site pseudo-joints are written as ``End Site``; other leaves get a zero ``End Site``.
    Angles in degrees with ``precision`` digits after the point. A :class:`Motion` is written on
    its rig's skeleton (:meth:`Motion.to_source`).
    """
    path = Path(path)
    src = motion.to_source() if isinstance(motion, Motion) else motion
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise MotionError(f"{path}: rotation order {order!r} must be a permutation of XYZ")
    fmt = f"{{:.{precision}f}}"
    kids = {k: [c for c, p in enumerate(src.parents) if p == k] for k in range(len(src.names))}
    out = ["HIERARCHY"]
    rot_ch = " ".join(f"{a}rotation" for a in order)
    channel_joints = []

    def emit(k: int, depth: int):
        ind = "  " * depth
        o = " ".join(fmt.format(x) for x in src.offsets[k])
        if src.end_site[k]:
            out.extend([f"{ind}End Site", f"{ind}{{", f"{ind}  OFFSET {o}", f"{ind}}}"])
            return
        head = "ROOT" if src.parents[k] < 0 else "JOINT"
        out.extend([f"{ind}{head} {src.names[k]}", f"{ind}{{", f"{ind}  OFFSET {o}"])
        if src.parents[k] < 0:
            out.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition {rot_ch}")
        else:
            out.append(f"{ind}  CHANNELS 3 {rot_ch}")
        channel_joints.append(k)
        for c in kids[k]:
            emit(c, depth + 1)
        if not kids[k]:
            ind2 = ind + "  "
            out.extend([f"{ind2}End Site", f"{ind2}{{", f"{ind2}  OFFSET 0 0 0", f"{ind2}}}"])
        out.append(f"{ind}}}")

    emit(0, 0)
    T = src.n_frames
    out += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / src.fps:.9g}"]
    cols = [src.translations[:, 0]]
    for k in channel_joints:
        cols.append(Rotation.from_matrix(src.rotations[:, k]).as_euler(order, degrees=True))
    table = np.concatenate(cols, 1)
    out += [" ".join(fmt.format(x) for x in row) for row in table]
    path.write_text("\n".join(out) + "\n")
    return path


# --------------------------------------------------------------------------- retargeting


def retarget(
    source: SourceMotion,
    names: Sequence[str],
    parents: Sequence[int],
    rest_joints: np.ndarray,
    joint_map: Mapping[str, str] | None = None,
    *,
    anchor: str | None = None,
    scale: float | None = None,
    reference_pitch: Mapping[str, float] | None = None,
    ground: bool = True,
    start_at_rest: bool = True,
) -> Motion:
    """Retarget a source motion onto a rig's skeleton (see the module docstring).

    Parameters
    ----------
    source : the motion as read.
    names, parents, rest_joints : the rig's J joints, (J,) and (J, 3) (rig units, y up).
    joint_map : rig joint name -> source joint name whose rotation it follows; default: the names
        the two skeletons share.
    anchor : rig joint whose position follows the source root; default the last rig joint mapped
        to the source root, else the rig's root.
    scale : rig units per source unit for the root path; default the ratio of leg lengths (the
        anchor's rest height above the lowest joint, rig over source).
    reference_pitch : rig joint name -> degrees to tilt that joint's source segment up before
        aligning (a flat-foot reference).
    ground : shift the clip so its lowest joint is at the rig's lowest rest joint height.
    start_at_rest : the anchor starts at its rest place (else the source's path from its rest root).
    """
    names = tuple(names)
    parents = tuple(int(p) for p in parents)
    rest = np.asarray(rest_joints, float)
    J = len(names)
    if rest.shape != (J, 3) or len(parents) != J:
        raise MotionError(
            f"{source.source}: rig needs (J, 3) joints and J parents, got {rest.shape}, {len(parents)}"
        )
    if joint_map is None:
        joint_map = {n: n for n in names if n in source.names}
    for a, b in joint_map.items():
        if a not in names:
            raise MotionError(f"{source.source}: joint map names unknown rig joint {a!r}")
        source.index(b)
    if not joint_map:
        raise MotionError(f"{source.source}: no rig joint is mapped to a source joint")
    kmap = {names.index(a): source.index(b) for a, b in joint_map.items()}
    C = np.asarray(source.axes, float)
    src_rest = source.rest_positions() @ C.T
    src_kids = {k: [c for c, p in enumerate(source.parents) if p == k] for k in range(len(source.names))}
    up = np.eye(3)[_UP]

    def is_descendant(m: int, k: int) -> bool:
        while m >= 0:
            m = source.parents[m]
            if m == k:
                return True
        return False

    align = {}
    for j, k in kmap.items():
        kids = [c for c, p in enumerate(parents) if p == j]
        align[j] = np.eye(3)
        if len(kids) != 1:
            continue
        c = kids[0]
        v = rest[c] - rest[j]
        m = kmap.get(c)
        if m is not None and is_descendant(m, k):
            u = src_rest[m] - src_rest[k]
        elif len(src_kids[k]) == 1:
            u = src_rest[src_kids[k][0]] - src_rest[k]
        else:
            continue
        if np.linalg.norm(u) < 1e-12 or np.linalg.norm(v) < 1e-12:
            continue
        pitch = (reference_pitch or {}).get(names[j])
        if pitch:
            ax = np.cross(u, up)
            if np.linalg.norm(ax) > 1e-9:
                u = rotation_about_axis(ax, math.radians(pitch)) @ u
        align[j] = rotation_between(v, u)

    W, P = source.world()  # source axes
    T = source.n_frames
    D = np.empty((T, J, 3, 3))
    for j in range(J):
        if j in kmap:
            D[:, j] = np.einsum("ab,tbc,dc,de->tae", C, W[:, kmap[j]], C, align[j])
        elif parents[j] >= 0:
            D[:, j] = D[:, parents[j]]
        else:
            D[:, j] = np.eye(3)
    local = D.copy()
    for j in range(1, J):
        local[:, j] = np.swapaxes(D[:, parents[j]], -1, -2) @ D[:, j]

    # the root path
    root_src = P[:, 0] @ C.T
    if anchor is None:
        on_root = [j for j, k in kmap.items() if k == 0]
        a = max(on_root) if on_root else 0
    else:
        if anchor not in names:
            raise MotionError(f"{source.source}: anchor {anchor!r} is not a rig joint")
        a = names.index(anchor)
    if scale is None:
        h_rig = rest[a, _UP] - rest[:, _UP].min()
        h_src = src_rest[0, _UP] - src_rest[:, _UP].min()
        scale = h_rig / h_src if h_rig > 1e-12 and h_src > 1e-12 else 1.0
    ref = root_src[0] if start_at_rest else src_rest[0]
    target = rest[a] + scale * (root_src - ref)
    zero = Motion(names, parents, rest, local, np.zeros((T, 3)), source.fps, source.source)
    q = zero.joint_positions()
    root_tr = target - q[:, a]
    if ground:
        lowest = (q[..., _UP] + root_tr[:, None, _UP]).min()
        root_tr[:, _UP] += rest[:, _UP].min() - lowest
    return Motion(names, parents, rest, local, root_tr, source.fps, source.source)


def retarget_pinocchio(
    source: SourceMotion,
    rest_joints: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    parents: Sequence[int] | None = None,
    *,
    params: MotionParams | None = None,
    **options,
) -> Motion:
    """Retarget a demo motion onto a rig of Pinocchio's human skeleton (18 joints, template order).

    ``rest_joints`` (18, 3) default to ``load_skeleton("human").scaled_positions``; each rig joint
    follows the file joint of its first child bone in :data:`BONE_CORRESP` (the clavicle file
    joints are unused: the rig's ``shoulders`` frame is shared by the back, head and both
    shoulders). The anchor is ``hips``; the ankles get ``params.pinocchio_foot_pitch_deg``
    (MotionParams, default ``default_options().motion``). ``options`` go to :func:`retarget`.
    """
    params = default_options().motion if params is None else params
    human = load_skeleton("human")
    names = tuple(human.names if names is None else names)
    parents = tuple(human.parents if parents is None else parents)
    rest = human.scaled_positions if rest_joints is None else np.asarray(rest_joints, float)
    if len(names) != len(BONE_CORRESP) + 1 or tuple(parents) != tuple(human.parents):
        raise MotionError(
            f"{source.source}: the Pinocchio demo motions (.txt) play only on rigs of the 18-joint human "
            f"template (this rig has {len(names)} joints); for a quadruped, horse or centaur rig give a .bvh "
            "whose joint names match the rig's, or use rigjax.demo.procedural_walk(rig) (a walk cycle for "
            "every template; `rigjax demo --kind quadruped` shows it)"
        )
    jmap = {}
    for j in range(len(names)):
        kids = [c for c, p in enumerate(parents) if p == j]
        if kids:
            jmap[names[j]] = source.names[BONE_CORRESP[kids[0] - 1]]
    pitch = float(params.pinocchio_foot_pitch_deg)
    ankles = {n: pitch for n, s in jmap.items() if s in (source.names[3], source.names[7])}
    options.setdefault("anchor", names[2])
    options.setdefault("reference_pitch", ankles)
    return retarget(source, names, parents, rest, jmap, **options)


def load_motion(
    path: str | Path,
    rest_joints: np.ndarray | None = None,
    names: Sequence[str] | None = None,
    parents: Sequence[int] | None = None,
    joint_map: Mapping[str, str] | None = None,
    *,
    params: MotionParams | None = None,
    **options,
) -> Motion:
    """Read a motion file and retarget it: ``.txt`` a Pinocchio demo motion (human rig), ``.bvh`` BVH.

    For BVH, ``names``, ``parents`` and ``rest_joints`` are required and ``joint_map`` defaults to
    the shared joint names. ``params`` (MotionParams) is for the demo motions.
    """
    path = Path(path)
    if path.suffix.lower() == ".bvh":
        if rest_joints is None or names is None or parents is None:
            raise MotionError(f"{path}: retargeting a BVH needs the rig's names, parents and rest joints")
        out = retarget(read_bvh(path), names, parents, rest_joints, joint_map, **options)
    else:
        src = read_pinocchio_motion(path, params)
        out = retarget_pinocchio(src, rest_joints, names, parents, params=params, **options)
    if not (np.all(np.isfinite(out.rotations)) and np.all(np.isfinite(out.root_translation))):
        raise MotionError(f"{path}: the retargeted motion is not finite (degenerate source skeleton?)")
    return out
