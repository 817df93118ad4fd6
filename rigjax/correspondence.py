"""Automatic correspondence between a template's joints and an artist's skeleton.

The ground-truth corpora of the test split carry no hand-written correspondence (and must not get one
by looking at them), so :func:`auto_correspondence` derives it from the artist's joint names, the tree
and the bind-pose positions with the rules the hand-written dev maps state in their comments
(``configs/correspondence/*.toml``):

* the character is put in the template frame first (``up`` -> +y, ``facing`` -> +z); there the
  template's ``l*`` joints sit at -x, the character's anatomical RIGHT, so which side a limb is on
  comes from its position, never from its name (some rigs name sides from the viewer);
* limbs are the chains that leave the midline; legs reach the ground, arms reach out sideways, a
  quadruped's front legs are the forward pair; names (``UpperArm``, ``LeftForeArm``, ``hand.l``,
  ``Palm``, ``Foot``, ``toe``, ``clavicle``, ``IK``, ``_end`` ...) pick the joints inside a chain, and
  chain order stands in where names are missing (``joint_N``);
* hips / shoulders = the spine joints the leg / arm chains hang from (a named hips or a spine joint
  near the limbs where the limbs hang from a body root); back = the spine joint nearest 30 % (human)
  or 50 % (quadruped) of the way from hips to shoulders; head = the named head above the shoulders,
  else the top of the central chain; foot = the most distal foot joint (toe / ball / hoof); tail =
  the most distal tail joint.
"""

from __future__ import annotations

import re

import numpy as np

__all__ = ["auto_correspondence", "frame_rotation", "name_tokens"]

HUMAN_JOINTS = ("shoulders", "back", "hips", "head", "lthigh", "lknee", "lankle", "lfoot", "rthigh", "rknee",
                "rankle", "rfoot", "lshoulder", "lelbow", "lhand", "rshoulder", "relbow", "rhand")
QUADRUPED_JOINTS = ("shoulders", "back", "hips", "neck", "head", "lthigh", "lhknee", "lhfoot", "rthigh",
                    "rhknee", "rhfoot", "lshoulder", "lfknee", "lffoot", "rshoulder", "rfknee", "rffoot",
                    "tail")

_AXES = {"x": 0, "y": 1, "z": 2}

# Token sets (lower case) that label a joint's part.
_END = {"end", "nub", "tip", "null", "dummy"}
_CONTROL = {"ik", "pole", "poletarget", "target", "control", "ctrl", "ctl", "orient", "roll", "locator",
            "helper", "master", "twist", "slot", "handslot", "weapon", "prop", "attach", "socket"}
_CONTROL_SUB = ("control", "ctrl", "orient", "pole", "target", "locator", "helper")
_SIDE_BONE = {"clavicle", "collar", "collarbone", "shoulder", "scapula", "pelvis"}
_HAND = {"hand", "palm", "fist"}
_WRIST = {"wrist", "carpal"}
_FINGER = {"finger", "thumb", "index", "middle", "ring", "pinky", "little", "pinkie", "knuckle"}
_FOREARM = {"forearm", "lowerarm", "elbow", "ulna", "radius"}
_UPPERARM = {"upperarm", "uparm", "humerus"}
_THIGH = {"thigh", "upperleg", "upleg", "femur"}
_SHIN = {"knee", "calf", "shin", "lowerleg", "lowleg", "tibia"}
_FOOT = {"foot", "ankle", "hoof"}
_TOE = {"toe", "toes", "ball", "toebase"}
_HEAD = {"head"}
_NECK = {"neck"}
_HIPS = {"hips", "hip", "pelvis"}
_SHOULDERS = {"shoulders", "chest", "upperchest", "thorax"}
_TAIL = {"tail"}
_SIDE_WORDS = {"l", "r", "left", "right"}
# parts of the head and other appendages that leave the midline but are no limbs
_FACE = {"ear", "ears", "eye", "eyes", "eyelid", "lid", "brow", "eyebrow", "jaw", "mouth", "lip", "cheek",
         "nose", "tongue", "tooth", "teeth", "hair", "horn", "antler", "beard", "mustache", "wing", "breast",
         "chest", "cape", "skirt", "dress", "cloth", "belt", "bag", "backpack", "hat", "weapon", "sword",
         "shield", "ponytail", "braid"}


def name_tokens(name: str) -> list[str]:
    """Lower-case word tokens of a joint name.

    ``mixamorig:LeftUpLeg`` -> ``[left, up, leg]``, ``Bip01 L Thigh`` -> ``[bip, 01, l, thigh]``,
    ``LThigh`` -> ``[l, thigh]``, ``FrontUpLeg.R`` -> ``[front, up, leg, r]``, ``Bone.003_end`` ->
    ``[bone, 003, end]``. Compound words are joined too (``upper arm`` / ``UpperArm`` also give
    ``upperarm``), see :func:`_labels`.
    """
    name = name.rsplit(":", 1)[-1]
    parts = re.split(r"[^A-Za-z0-9]+", name)
    out: list[str] = []
    for p in parts:
        # camelCase and ACRONYMWord boundaries, digit runs
        for t in re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|[0-9]+", p):
            out.append(t.lower())
    return out


def _labels(name: str) -> set[str]:
    """The set of tokens plus the joined neighbour pairs (``upper``+``arm`` -> ``upperarm``)."""
    toks = name_tokens(name)
    s = set(toks)
    for a, b in zip(toks, toks[1:]):
        s.add(a + b)
    for a in ("upper", "up"):
        if a in s and "arm" in s:
            s.add("upperarm")
        if a in s and "leg" in s:
            s.add("upperleg")
    for a in ("lower", "low", "fore"):
        if a in s and "arm" in s:
            s.add("forearm")
        if a in s and "leg" in s:
            s.add("lowerleg")
    return s


def frame_rotation(up: str = "+y", facing: str = "+z") -> np.ndarray:
    """The rotation R (3, 3) that takes a character with ``up`` / ``facing`` (``"+x"``, ``"-z"``, ...)
    to the template frame (+y up, facing +z): rows are its anatomical left, up and facing axes, so
    ``P @ R.T`` is the upright copy (Pinocchio rigs ``V @ R.T``; joints map back as ``P @ R``)."""
    u, f = _axis(up), _axis(facing)
    if abs(float(u @ f)) > 1e-9:
        raise ValueError(f"up {up!r} and facing {facing!r} must be perpendicular")
    left = np.cross(u, f)
    return np.stack([left, u, f]).astype(np.float64)


def _axis(spec: str) -> np.ndarray:
    s = str(spec).strip().lower()
    sign = -1.0 if s.startswith("-") else 1.0
    k = s.lstrip("+-")
    if k not in _AXES:
        raise ValueError(f"axis must be one of +x -x +y -y +z -z, got {spec!r}")
    v = np.zeros(3)
    v[_AXES[k]] = sign
    return v


class _Skel:
    """The artist skeleton in the template frame, with name labels and tree helpers."""

    def __init__(self, names, parents, positions, up, facing):
        self.names = [str(n) for n in names]
        self.n = len(self.names)
        self.parents = np.asarray(parents, dtype=np.int64).reshape(-1)
        P = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if len(self.parents) != self.n or len(P) != self.n:
            raise ValueError("names, parents and positions must have one entry per joint")
        self.P = P @ frame_rotation(up, facing).T
        self.labels = [_labels(n) for n in self.names]
        self.children: list[list[int]] = [[] for _ in range(self.n)]
        for i, p in enumerate(self.parents):
            if p >= 0:
                self.children[int(p)].append(i)
        self.end = np.array([bool(lab & _END) or n.lower().endswith("end") for n, lab in
                             zip(self.names, self.labels)])
        low = [n.lower() for n in self.names]
        self.control = np.array([bool(lab & _CONTROL) or any(w in n for w in _CONTROL_SUB)
                                 for n, lab in zip(low, self.labels)])
        self.pole = np.array([any(w in n for w in ("pole", "orient", "target")) for n in low])
        self.ok = ~self.end & ~self.control  # joints that may be mapped
        body = self.P[self.ok] if self.ok.any() else self.P
        self.H = float(np.ptp(body, axis=0).max()) or 1.0
        self.floor = float(body[:, 1].min())
        self.x0 = float(np.median(body[:, 0]))
        self.lat = self.P[:, 0] - self.x0
        self.named_side = np.array([bool(lab & _SIDE_WORDS) for lab in self.labels])
        self.central = (np.abs(self.lat) < 0.02 * self.H) & ~self.named_side
        self.depth = np.array([self._depth(i) for i in range(self.n)])

    def _depth(self, i):
        d = 0
        while self.parents[i] >= 0 and d <= self.n:
            i, d = int(self.parents[i]), d + 1
        return d

    def has(self, i, words):
        return bool(self.labels[i] & words)

    def ancestors(self, i):
        out = []
        while self.parents[i] >= 0 and len(out) <= self.n:
            i = int(self.parents[i])
            out.append(i)
        return out

    def is_ancestor(self, a, b):
        """a is a strict ancestor of b."""
        return a in self.ancestors(b)

    def lca(self, idx):
        idx = [i for i in idx if i is not None]
        if not idx:
            return None
        common = None
        for i in idx:
            chain = [i] + self.ancestors(i)
            common = chain if common is None else [c for c in common if c in chain]
        return common[0] if common else None

    def subtree(self, i):
        out, stack = [], [i]
        while stack:
            k = stack.pop()
            out.append(k)
            stack.extend(self.children[k])
        return out

    def ok_children(self, i):
        return [c for c in self.children[i] if self.ok[c]]

    def reach(self, i):
        """Largest distance from joint i to a mappable joint of its subtree."""
        sub = [k for k in self.subtree(i) if self.ok[k]]
        return float(np.linalg.norm(self.P[sub] - self.P[i], axis=1).max()) if sub else 0.0

    def chain(self, root):
        """Follow the mappable child reaching furthest: the joints of one limb from its root."""
        out, i = [root], root
        while True:
            kids = self.ok_children(i)
            if not kids:
                return out
            i = max(kids, key=lambda c: (self.reach(c) + float(np.linalg.norm(self.P[c] - self.P[i])), -c))
            out.append(i)


def _limb_roots(sk: _Skel) -> list[int]:
    """Mappable lateral joints whose parent is on the midline (or that are roots): where limbs start."""
    out = []
    for i in range(sk.n):
        if not sk.ok[i] or sk.central[i] or sk.has(i, _FACE):
            continue
        p = int(sk.parents[i])
        if p < 0 or sk.central[p] or not sk.ok[p]:
            out.append(i)
    return out


def _side(sk: _Skel, joints: list[int]) -> int:
    """-1 (anatomical right, template l*) or +1: the side of a chain's most lateral joint."""
    k = max(joints, key=lambda j: abs(sk.lat[j]))
    return int(np.sign(sk.lat[k])) if abs(sk.lat[k]) >= 0.02 * sk.H else 0


def _completion(sk: _Skel, chain: list[int], taken: set[int]) -> list[int]:
    """Joints outside the chain's tree path that continue a leg downwards (IK feet hung elsewhere),
    top to bottom: same side, below the chain's last joint, within a cone under it."""
    c = chain[-1]
    pc = sk.P[c]
    side = np.sign(sk.lat[c])
    cand = []
    for k in range(sk.n):
        if k in taken or k in chain or not sk.ok[k] or sk.central[k]:
            continue
        if np.sign(sk.lat[k]) != side or abs(sk.lat[k]) < 0.5 * abs(sk.lat[c]):
            continue
        drop = pc[1] - sk.P[k, 1]
        if drop < 0.02 * sk.H:
            continue
        horiz = float(np.hypot(*(sk.P[k, [0, 2]] - pc[[0, 2]])))
        if horiz <= 0.5 * drop + 0.05 * sk.H:
            cand.append(k)
    return sorted(cand, key=lambda k: -sk.P[k, 1])


def _skip_side_bone(sk: _Skel, chain: list[int], lateral_rule: bool) -> int:
    """Index in the chain of the limb's first real joint (past a clavicle / scapula / pelvis side bone)."""
    if len(chain) < 2:
        return 0
    i0 = chain[0]
    if sk.has(i0, _SIDE_BONE) and not (sk.has(i0, _UPPERARM | _THIGH)):
        return 1
    if lateral_rule:
        d = sk.P[chain[1]] - sk.P[i0]
        if abs(d[0]) > 0.8 * (np.linalg.norm(d) + 1e-12):
            return 1
    return 0


def _end_leaf(sk: _Skel, i: int):
    """The lowest end leaf (``*_end``, ``*Nub``) hanging from joint i, else None."""
    ends = [c for c in sk.children[i] if sk.end[c] and not sk.children[c]]
    return min(ends, key=lambda c: (sk.P[c, 1], c)) if ends else None


def _grounded(sk: _Skel, joints: list[int]) -> bool:
    return bool(joints) and float(sk.P[joints, 1].min()) - sk.floor < 0.12 * sk.H


def _count(sk: _Skel, joints, words) -> int:
    return sum(1 for k in joints if sk.has(k, words))


def _arm_joints(sk: _Skel, chain: list[int], taken: set[int]):
    """(upper arm, forearm, hand) of an arm chain (None where missing)."""
    k0 = _skip_side_bone(sk, chain, lateral_rule=False)
    if (not sk.has(chain[k0], _UPPERARM | {"arm"}) and k0 + 1 < len(chain)
            and sk.has(chain[k0 + 1], _UPPERARM)):
        k0 += 1
    arm = chain[k0:]
    hand = next((k for k in arm if sk.has(k, _HAND) and not sk.has(k, _FINGER)), None)
    if hand is None:
        hand = next((k for k in arm if sk.has(k, _WRIST)), None)
    if hand is None:
        # fingers hanging from the forearm: the middle finger's base stands for the hand
        for k in arm:
            kids = sk.ok_children(k)
            if len(kids) >= 2 and sum(sk.has(c, _FINGER) for c in kids) >= 2:
                hand = next((c for c in kids if sk.has(c, {"middle"})), None)
                if hand is None:
                    hand = k if not sk.has(k, _FOREARM) else arm[arm.index(k) + 1]
                break
    if hand is None and len(arm) >= 3:
        hand = arm[2]
    if hand is None and len(arm) == 2 and _end_leaf(sk, arm[1]) is not None:
        # the arm ends at the elbow with an end leaf: that leaf marks the wrist
        return arm[0], arm[1], _end_leaf(sk, arm[1])
    if hand is None and len(arm) == 2:
        # the arm ends at the elbow: the joint (often an IK control) where the wrist would be
        s, e = sk.P[arm[0]], sk.P[arm[1]]
        u = e - s
        guess = e + u
        d = np.linalg.norm(sk.P - guess, axis=1)
        beyond = (sk.P - e) @ u / max(float(u @ u), 1e-12) > 0.5
        d[~beyond | sk.end | sk.pole] = np.inf
        d[list(taken) + arm] = np.inf
        k = int(np.argmin(d))
        if d[k] <= np.linalg.norm(u):
            return arm[0], arm[1], k
        return arm[0], arm[1], None
    if hand is None:
        return (arm[0] if arm else None), None, None
    hi = arm.index(hand) if hand in arm else len(arm)
    before = [k for k in arm[:hi] if not sk.has(k, _WRIST | _HAND)]
    fore = next((k for k in reversed(before) if sk.has(k, _FOREARM)), before[-1] if before else None)
    fi = before.index(fore) if fore in before else 0
    upper_c = before[:fi]
    upper = next((k for k in reversed(upper_c) if sk.has(k, _UPPERARM | {"arm"})),
                 upper_c[-1] if upper_c else None)
    return upper, fore, hand


def _leg_joints(sk: _Skel, chain: list[int], extra: list[int], human: bool):
    """(thigh, knee, ankle, foot) of a leg: chain plus its completion below (None where missing)."""
    k0 = _skip_side_bone(sk, chain, lateral_rule=True)
    leg = chain[k0:] + extra
    thigh = leg[0] if leg else None
    knee = leg[1] if len(leg) > 1 else None
    if not human:
        rest = leg[1:]
        foot = min(rest, key=lambda k: (sk.P[k, 1], -sk.depth[k])) if rest else None
        if len(leg) == 2 and _end_leaf(sk, leg[1]) is not None:
            foot = _end_leaf(sk, leg[1])  # no joint below the knee: its end leaf marks the foot
        return thigh, knee, None, foot
    ankle = leg[2] if len(leg) > 2 else None
    if ankle is None and knee is not None:
        ankle = _end_leaf(sk, knee)  # no joint below the knee: its end leaf marks the ankle
    named = [k for k in leg[2:] if sk.has(k, _FOOT) and not sk.has(k, _TOE)]
    if named:
        ankle = named[0]
    foot = None
    if ankle is not None:
        kids = sk.ok_children(ankle)
        toes = [c for c in kids if sk.has(c, _TOE)]
        if toes:
            foot = toes[0]
        elif kids:
            foot = max(kids, key=lambda c: sk.P[c, 2])
    return thigh, knee, ankle, foot


def _pick(sk: _Skel, roots: list[int], full) -> int:
    """The leg among chains whose feet stand together: the longest (with completion), then highest."""
    return max(roots, key=lambda r: (len(full(r)), sk.P[r, 1], -r))


def _spine_between(sk: _Skel, hips, shoulders, frac: float):
    """The spine joint nearest ``frac`` of the way from hips to shoulders (None when none between)."""
    if hips is None or shoulders is None or hips == shoulders:
        return None
    a, b = sk.P[hips], sk.P[shoulders]
    d = b - a
    L2 = float(d @ d)
    if L2 <= 0:
        return None
    lca = sk.lca([hips, shoulders])
    path = set()
    for end in (hips, shoulders):
        i = end
        while i is not None and i != lca and i >= 0:
            path.add(i)
            i = int(sk.parents[i]) if sk.parents[i] >= 0 else None
    path -= {hips, shoulders}
    cand = {}
    for k in range(sk.n):
        if not sk.ok[k] or not sk.central[k] or k in (hips, shoulders):
            continue
        t = float((sk.P[k] - a) @ d) / L2
        perp = float(np.linalg.norm(sk.P[k] - a - t * d))
        if k in path and 0.0 < t < 1.0:
            cand[k] = t
        elif 0.05 < t < 0.95 and perp < 0.25 * np.sqrt(L2):
            cand[k] = t
    if not cand:
        return None
    return min(cand, key=lambda k: (abs(cand[k] - frac), k))


def _central_chain(sk: _Skel, start, exclude: set[int]) -> list[int]:
    """From ``start``, follow the central child reaching furthest (neck and head above the shoulders)."""
    out, i = [], start
    while True:
        kids = [c for c in sk.ok_children(i) if sk.central[c] and c not in exclude]
        if not kids:
            return out
        i = max(kids, key=lambda c: (sk.reach(c) + float(np.linalg.norm(sk.P[c] - sk.P[i])), -c))
        out.append(i)


def auto_correspondence(names, parents, positions, template: str, *, up: str = "+y",
                        facing: str = "+z") -> dict[str, str | None]:
    """Map each template joint to an artist joint, from names, tree and bind-pose geometry.

    Parameters
    ----------
    names : sequence of J artist joint names.
    parents : (J,) int, parent index per joint, -1 for a root (several roots allowed: IK controls).
    positions : (J, 3) float, bind-pose joint positions (any units).
    template : ``"human"`` or ``"quadruped"`` (Pinocchio's built-in skeletons).
    up, facing : the character's up and facing axes in ``positions`` (``"+y"``, ``"-z"``, ...).

    Returns
    -------
    dict {template joint name: artist joint name or None}, every template joint a key. The template's
    ``l*`` joints get the character's anatomical right side (the template frame's -x).

    Raises
    ------
    ValueError for an unknown template, bad axes or inconsistent array lengths.
    """
    if template not in ("human", "quadruped"):
        raise ValueError(f"auto_correspondence: template must be 'human' or 'quadruped', got {template!r}")
    sk = _Skel(names, parents, positions, up, facing)
    human = template == "human"
    keys = HUMAN_JOINTS if human else QUADRUPED_JOINTS
    m: dict[str, int | None] = dict.fromkeys(keys)
    if sk.n == 0:
        return dict.fromkeys(keys)

    roots = _limb_roots(sk)
    chains = {r: sk.chain(r) for r in roots}
    side = {r: _side(sk, chains[r]) for r in roots}
    roots = [r for r in roots if side[r] != 0]
    leg_words = _THIGH | _SHIN | _FOOT | _TOE | {"leg"}
    arm_words = _UPPERARM | _FOREARM | _HAND | _WRIST | {"arm"}
    # a chain's completion may not take joints of another limb's multi-joint chain
    multi = {r: set(chains[r]) for r in roots if len(chains[r]) >= 2}

    def full(r):
        others = set().union(*(v for k, v in multi.items() if k != r)) if multi else set()
        return chains[r] + _completion(sk, chains[r], others)

    def bottom(r):  # the limb's joints and their end leaves (a leg's "_end" leaf often marks the sole)
        return [k for j in full(r) for k in [j] + [c for c in sk.children[j] if sk.end[c]]]

    grounded = [r for r in roots if _grounded(sk, bottom(r))]
    legs: dict[str, int] = {}  # side key -> chain root
    for sd in (-1, 1):  # -1: anatomical right = template l*
        g = [r for r in grounded if side[r] == sd]
        if not g:
            continue
        if human:
            legs[f"{sd}"] = max(g, key=lambda r: (_count(sk, full(r), leg_words), len(full(r)),
                                                  -sk.P[r, 1], -r))
            continue
        # quadruped: split the grounded chains at the largest gap of their feet along the body
        fz = {r: float(sk.P[min(full(r), key=lambda k: sk.P[k, 1]), 2]) for r in g}
        order = sorted(g, key=lambda r: fz[r])
        if len(order) >= 2:
            gaps = [fz[b] - fz[a] for a, b in zip(order, order[1:])]
            cut = int(np.argmax(gaps)) + 1
            if gaps[cut - 1] > 0.1 * sk.H:
                legs[f"b{sd}"], legs[f"f{sd}"] = _pick(sk, order[:cut], full), _pick(sk, order[cut:], full)
                continue
        centre = float(np.median(sk.P[sk.ok, 2]))
        legs[("f" if fz[order[0]] > centre else "b") + f"{sd}"] = _pick(sk, order, full)
    taken: set[int] = set()
    for r in legs.values():
        taken.update(full(r))
    arms: dict[int, int] = {}
    if human:
        leg_top = max((sk.P[r, 1] for r in legs.values()), default=-np.inf)
        for sd in (-1, 1):
            c = [r for r in roots if side[r] == sd and r not in legs.values() and not set(chains[r]) & taken
                 and sk.P[r, 1] > leg_top]
            if c:
                arms[sd] = max(c, key=lambda r: (_count(sk, chains[r], arm_words),
                                                 float(np.abs(sk.lat[chains[r]]).max()), -r))
        for r in arms.values():
            taken.update(chains[r])

    pre = {-1: "l", 1: "r"}
    if human:
        for sd, r in arms.items():
            up_, fore, hand = _arm_joints(sk, chains[r], taken)
            m[pre[sd] + "shoulder"], m[pre[sd] + "elbow"], m[pre[sd] + "hand"] = up_, fore, hand
        for key, r in legs.items():
            p = pre[int(key)]
            thigh, knee, ankle, foot = _leg_joints(sk, chains[r], full(r)[len(chains[r]):], True)
            m[p + "thigh"], m[p + "knee"], m[p + "ankle"], m[p + "foot"] = thigh, knee, ankle, foot
    else:
        for key, r in legs.items():
            p = pre[int(key[1:])]
            top, knee, _, foot = _leg_joints(sk, chains[r], full(r)[len(chains[r]):], False)
            if key[0] == "f":
                m[p + "shoulder"], m[p + "fknee"], m[p + "ffoot"] = top, knee, foot
            else:
                m[p + "thigh"], m[p + "hknee"], m[p + "hfoot"] = top, knee, foot

    central = [k for k in range(sk.n) if sk.ok[k] and sk.central[k]]
    # hips: a named hips on the midline, else the joint the leg chains hang from
    hind = [legs[k] for k in legs if (human or k.startswith("b"))]
    fore_roots = list(arms.values()) if human else [legs[k] for k in legs if k.startswith("f")]
    named_hips = [k for k in central if sk.has(k, _HIPS)]
    hips = min(named_hips, key=lambda k: (sk.depth[k], k)) if named_hips else None
    if hips is None and hind:
        hips = sk.lca(hind)
        if hips is not None and not sk.ok[hips]:
            hips = None
    # shoulders: the joint the arm / front-leg chains hang from, when that is above the hips
    shoulders = None
    if fore_roots:
        s = sk.lca(fore_roots)
        if s is not None and sk.ok[s] and (hips is None or not (s == hips or sk.is_ancestor(s, hips))):
            shoulders = s
        else:
            mid = sk.P[fore_roots].mean(axis=0)
            cand = [k for k in central if hips is None or (k != hips and not sk.is_ancestor(k, hips))]
            named = [k for k in cand if sk.has(k, _SHOULDERS)]
            cand = named or cand
            if cand:
                shoulders = min(cand, key=lambda k: (float(np.linalg.norm(sk.P[k] - mid)), k))
    m["hips"], m["shoulders"] = hips, shoulders
    m["back"] = _spine_between(sk, hips, shoulders, 0.3 if human else 0.5)

    # head (and a quadruped's neck): above the shoulders
    if shoulders is not None:
        above = [k for k in sk.subtree(shoulders) if k != shoulders and sk.ok[k] and sk.central[k]]
        heads = [k for k in above if sk.has(k, _HEAD)]
        exclude = set(taken) | {hips} if hips is not None else set(taken)
        cc = _central_chain(sk, shoulders, exclude)
        head = min(heads, key=lambda k: (sk.depth[k], k)) if heads else (cc[-1] if cc else None)
        m["head"] = head
        if not human and head is not None:
            path = [k for k in sk.ancestors(head) if k != shoulders and sk.is_ancestor(shoulders, k)][::-1]
            necks = [k for k in path if sk.has(k, _NECK)]
            m["neck"] = necks[0] if necks else (path[0] if path else None)
    if not human and hips is not None:
        spine = {m[k] for k in ("hips", "back", "shoulders", "neck", "head") if m[k] is not None}
        tails = [k for k in central if sk.has(k, _TAIL) and k not in spine]
        if tails:
            m["tail"] = max(tails, key=lambda k: (sk.depth[k], -sk.P[k, 2], -k))
        else:
            behind = [k for k in central if k not in spine and k not in taken
                      and sk.P[k, 2] < sk.P[hips, 2] - 0.03 * sk.H]
            if behind:
                m["tail"] = min(behind, key=lambda k: (sk.P[k, 2], k))
    return {k: (None if v is None else sk.names[int(v)]) for k, v in m.items()}
