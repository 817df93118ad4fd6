"""Orientation search: find the rotation that puts a character in the templates' frame.

Templates use Pinocchio's frame: y up, the character faces +z, its left at -x. A rotation ``R``
here always means "rig ``V @ R.T``" (as ``rigjax.rig(rotate=R)``).
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np

from .errors import EmbeddingError
from .geometry import axis_vector, map_hints, rotation_about_axis
from .params import EmbeddingParams, OrientParams, default_options
from .search import discrete_embed, prepare_search

#: Rotations are about the centre of the normalized unit cube (where the mesh's bbox is centred).
CENTRE = np.array([0.5, 0.5, 0.5])


def axis_rotations() -> np.ndarray:
    """(24, 3, 3) the proper rotations that map coordinate axes to coordinate axes (identity first)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            R = np.zeros((3, 3))
            R[np.arange(3), perm] = signs
            if np.linalg.det(R) > 0:
                out.append(R)
    out.sort(key=lambda R: -np.trace(R))  # identity first
    return np.asarray(out)


def axis_angle(axis, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about ``axis`` (a 3-vector, any length > 0), right-handed."""
    return rotation_about_axis(axis, np.radians(float(degrees)))


def yaw(degrees: float) -> np.ndarray:
    """Rotation about the template's up axis (+y)."""
    return axis_angle((0.0, 1.0, 0.0), degrees)


def rotate_points(X, R, centre=CENTRE) -> np.ndarray:
    """``(X - centre) @ R.T + centre``."""
    X = np.asarray(X, dtype=np.float64)
    return (X - centre) @ np.asarray(R).T + centre


def rotated_graph(graph, R, centre=CENTRE):
    """A copy of a :class:`rigjax.graph.Graph` with its sphere centres rotated about ``centre``.

    Radii, edges, shortest-path distances and predecessors are rotation invariant and shared
    (no copy): the cost is one (n, 3) matrix product."""
    return dataclasses.replace(graph, centres=rotate_points(graph.centres, R, centre))


def angle_between(R1, R2) -> float:
    """Geodesic angle in degrees between two rotations."""
    c = (np.trace(np.asarray(R1).T @ np.asarray(R2)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def same_rotation(R1, R2, atol: float = 1e-9) -> bool:
    """Whether two rotations are one up to rounding (products of snapped frames are not exact, and
    the angle of nearly equal rotations is ill-conditioned: use the entries)."""
    return bool(np.allclose(np.asarray(R1), np.asarray(R2), atol=atol))


# ----------------------------------------------------------------------------------------------
# Front/back cues. Each is a signed number, in units of the mesh height H, computed in a candidate
# frame (y up, +z the candidate front) from the embedding's joints, the mesh vertices and the
# sphere graph; positive means "+z looks like the front". The discrete penalty hardly tells a
# frame from its 180-degree yaw partner (a human is nearly front/back symmetric for the
# template), so the search decides between the two with these.


def _band(V, lo, hi, axis=1):
    return (V[:, axis] >= lo) & (V[:, axis] < hi)


def _toe_cue(V, ankles, H, foot_band=0.05, leg_band=(0.08, 0.25), radius=0.12) -> float:
    """Feet reach forward of the legs: per foot, mean z of the vertices in the lowest
    ``foot_band`` of the height near the ankle minus mean z of those in ``leg_band`` (shins)."""
    y0 = V[:, 1].min()
    out = []
    for a in ankles:
        near = np.abs(V[:, 0] - a[0]) < radius * H
        foot = near & (V[:, 1] < y0 + foot_band * H)
        leg = near & _band(V, y0 + leg_band[0] * H, y0 + leg_band[1] * H)
        if foot.sum() >= 3 and leg.sum() >= 3:
            out.append((V[foot, 2].mean() - V[leg, 2].mean()) / H)
    return float(np.mean(out)) if out else 0.0


def frame_cues(names, joints, vertices, centres=None, radii=None) -> dict[str, float]:
    """Front/back cues of one candidate frame (see the module text); keys depend on the template
    (human cues if it has ``lhand``/``lankle``, four-legged cues if it has ``tail``)."""
    V = np.asarray(vertices, dtype=np.float64)
    J = {n: np.asarray(p, dtype=np.float64) for n, p in zip(names, joints)}
    H = float(np.ptp(V[:, 1])) or 1.0
    cues: dict[str, float] = {}
    if "lankle" in J and "rankle" in J:  # bipeds
        cues["toe_mesh"] = _toe_cue(V, [J["lankle"], J["rankle"]], H)
        cues["foot_joint"] = float(np.mean([J[s + "foot"][2] - J[s + "ankle"][2] for s in "lr"]) / H)
        cues["knee"] = float(np.mean([
            J[s + "knee"][2] - 0.5 * (J[s + "thigh"][2] + J[s + "ankle"][2]) for s in "lr"]) / H)
        if "head" in J and "shoulders" in J:
            h, s = J["head"], J["shoulders"]
            sel = (V[:, 1] > 0.5 * (h[1] + s[1])) & (np.abs(V[:, 0] - h[0]) < max(h[1] - s[1], 0.02))
            if sel.sum() >= 3:
                z = V[sel, 2]
                cues["face_extent"] = float((z.max() + z.min() - 2 * h[2]) / H)
                cues["face_mean"] = float((z.mean() - h[2]) / H)
        if "hips" in J and "shoulders" in J:
            hp, s = J["hips"], J["shoulders"]
            half = 0.5 * abs(J["lshoulder"][0] - J["rshoulder"][0]) if "lshoulder" in J else 0.05
            sel = _band(V, hp[1], s[1]) & (np.abs(V[:, 0] - hp[0]) < half)
            if sel.sum() >= 3:
                z = V[sel, 2]
                mid = 0.5 * (hp[2] + s[2])
                cues["torso_extent"] = float((z.max() + z.min() - 2 * mid) / H)
        if "lhand" in J:
            cues["hands"] = float(np.mean([J[s + "hand"][2] - J[s + "shoulder"][2] for s in "lr"]) / H)
    if "tail" in J and "shoulders" in J and "hips" in J:  # four legs
        fz, bz = J["shoulders"][2], J["hips"][2]
        front, back = V[:, 2] > fz, V[:, 2] < bz
        ymax = V[:, 1].max()
        cues["head_high"] = float(
            ((V[front, 1].max() if front.any() else ymax) - (V[back, 1].max() if back.any() else ymax)) / H)
        cues["front_vertices"] = float((front.sum() - back.sum()) / len(V))
        cues["front_reach"] = float(((V[:, 2].max() - fz) - (bz - V[:, 2].min())) / H)
        cues["head_tail_y"] = float((J["head"][1] - J["tail"][1]) / H)
        if centres is not None:
            C, r = np.asarray(centres), np.asarray(radii)
            f, b = C[:, 2] > fz, C[:, 2] < bz
            vol = r**3
            cues["front_volume"] = float((vol[f].sum() - vol[b].sum()) / vol.sum())
            cues["front_thick"] = float(
                ((r[f].max() if f.any() else 0.0) - (r[b].max() if b.any() else 0.0)) / H)
            near = lambda p: float(r[np.argmin(np.linalg.norm(C - p, axis=1))])  # noqa: E731
            cues["tail_thin"] = float((near(J["head"]) - near(J["tail"])) / H)
        feet = [J[n] for n in ("lhfoot", "rhfoot", "lffoot", "rffoot") if n in J]
        knees = [J[n] for n in ("lhknee", "rhknee", "lfknee", "rfknee") if n in J]
        if knees:
            cues["toe_mesh"] = _toe_cue(V, feet, H)
    return cues


# ----------------------------------------------------------------------------------------------
# Mirror symmetry. Characters are built left/right symmetric, so the plane that maps the surface
# onto itself gives the lateral axis exactly; snapping it to a coordinate axis undoes a turn about
# the up axis that the 24 axis frames cannot (a turned character otherwise gets yaws from a grid).


@dataclasses.dataclass(frozen=True)
class MirrorPlane:
    """The best mirror plane of a surface: ``normal`` (3,) unit vector, ``offset`` (the plane is
    ``x @ normal == offset``, same units as the vertices), ``residual``: mean distance from the
    mirrored surface samples to the nearest sample, in bounding-box diagonals, each distance capped
    at ``cap`` (a held prop costs at most ``cap``); about 0.005 for a symmetric mesh."""

    normal: np.ndarray
    offset: float
    residual: float


def _hemisphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the hemisphere z > 0 (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n
    r = np.sqrt(1.0 - z * z)
    t = np.pi * (1.0 + np.sqrt(5.0)) * i
    return np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)


def mirror_plane(vertices, faces, params: OrientParams | None = None, cap: float = 0.05) -> MirrorPlane:
    """The mirror plane of a triangle mesh (:class:`MirrorPlane`).

    vertices : (V, 3), faces : (F, 3). ``[orient] mirror_samples`` surface points (area-weighted,
    fixed seed) are mirrored through candidate planes (through the median of the samples along
    the normal) and matched to four times as many. The candidates are the principal axes (for a
    symmetric shape the mirror normal is one) and ``mirror_directions`` directions over the
    hemisphere, screened with an eighth of the points; the best two are refined by Nelder-Mead
    (half of the points) and scored with all.
    About 0.1 s. No library finds a mirror plane; the nearest-neighbour queries are scipy's."""
    import trimesh
    from scipy.optimize import minimize
    from scipy.spatial import cKDTree

    params = default_options().orient if params is None else params
    V = np.asarray(vertices, dtype=np.float64)
    diag = float(np.linalg.norm(np.ptp(V, axis=0))) or 1.0
    # The mirrored points are a subsample of a denser target set: a symmetric surface then scores
    # near the target's sample spacing, far below a posed or lopsided one.
    m = int(params.mirror_samples)
    T, _ = trimesh.sample.sample_surface(trimesh.Trimesh(V, np.asarray(faces), process=False), 4 * m, seed=0)
    tree = cKDTree(T)
    P = T[:m]  # the samples are in random order: any prefix is a subsample

    def residuals(N, X):
        """(k,) capped mean mirror distance of the points X for each of the k unit normals N."""
        H = X @ N.T - np.median(T @ N.T, axis=0)  # (n, k) signed heights above each plane
        Q = X[None] - 2.0 * H.T[..., None] * N[:, None]  # (k, n, 3) mirrored points
        d, _ = tree.query(Q.reshape(-1, 3), distance_upper_bound=cap * diag)  # inf beyond the cap
        return np.mean(np.minimum(d.reshape(len(N), -1) / diag, cap), axis=1)

    def tilted(x, n0, e1, e2):
        n = n0 + x[0] * e1 + x[1] * e2
        return float(residuals((n / np.linalg.norm(n))[None], P[: max(m // 2, 1)])[0])

    _, E = np.linalg.eigh(np.cov(P.T))
    cands = np.concatenate([E.T, _hemisphere(int(params.mirror_directions))])
    first = np.argsort(residuals(cands, P[: max(m // 8, 1)]))[:2]
    best = (np.inf, cands[0])
    for n0 in cands[first]:
        a = np.eye(3)[int(np.argmin(np.abs(n0)))]
        e1 = np.cross(n0, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n0, e1)
        step = 0.05  # radians: about the spacing of the hemisphere's directions over 4
        r = minimize(tilted, np.zeros(2), args=(n0, e1, e2), method="Nelder-Mead",
                     options={"xatol": 2e-3, "fatol": 1e-6, "maxiter": 40,
                              "initial_simplex": [[0.0, 0.0], [step, 0.0], [0.0, step]]})
        if r.fun < best[0]:
            n = n0 + r.x[0] * e1 + r.x[1] * e2
            best = (float(r.fun), n / np.linalg.norm(n))
    n = best[1]
    return MirrorPlane(normal=n, offset=float(np.median(T @ n)), residual=float(residuals(n[None], P)[0]))


def mirror_angle(R, normal) -> float:
    """Degrees between the template's x axis of frame ``R`` (rig ``V @ R.T``), taken back to the
    mesh's frame, and the line of the mirror plane's ``normal`` (0..90)."""
    c = abs(float(np.asarray(R)[0] @ np.asarray(normal))) / float(np.linalg.norm(normal))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def snap_to_axis(direction) -> tuple[np.ndarray, float]:
    """The least rotation S that turns ``direction`` (3,) onto the nearest signed coordinate axis,
    and its angle in degrees."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    k = int(np.argmax(np.abs(d)))
    a = np.zeros(3)
    a[k] = np.sign(d[k])
    axis = np.cross(d, a)
    angle = float(np.arctan2(np.linalg.norm(axis), d @ a))
    if np.linalg.norm(axis) < 1e-12:
        return np.eye(3), 0.0
    return rotation_about_axis(axis, angle), float(np.degrees(angle))


# ----------------------------------------------------------------------------------------------
# The search

@dataclasses.dataclass(frozen=True, eq=False)
class OrientResult:
    """The chosen frame.

    R : (3, 3) rotation (rig ``V @ R.T``, e.g. ``rigjax.rig(mesh, rotate=R)``).
    penalty : discrete penalty in that frame. embedding : its rigjax.search.Embedding (joints in the
        rotated normalized frame, about the cube centre).
    runner_up : (3, 3) the 180-degree yaw partner (front/back the other way) and
        runner_up_penalty its penalty.
    front_score : sum of the cue votes for R over runner_up (> 0; near 0 = undecided; at most the
        number of cues).
    axis_runner_up, axis_runner_up_penalty : the best frame with another up or body axis (neither
        R's yaws nor its partner's): a penalty close to ``penalty`` means the axes are unsure.
    cues : {"chosen": {...}, "runner_up": {...}} raw cue values; votes : {cue: vote}.
    candidates : [(R, penalty)] every frame screened (a frame whose search's lower bound showed it
        could change nothing is not). seconds : wall time.
    beat : the ``beat`` the search was given: frames whose penalty could not be below it were not
        searched, so ``penalty`` (when at least ``beat``) and ``axis_runner_up_penalty`` (when above
        it) are only some frame's, not the least (inf: every frame was searched).
    snap, snap_degrees : the rotation the 24 frames were turned by first (from the mirror plane;
        identity when none) and its angle. yaws_tried : whether ``[orient] yaw_degrees`` were tried.
    mirror_used : whether a clear mirror plane decided the frames (False without one, and when a
        frame off it fitted far better: ``[orient] mirror_overrule``).
    """

    R: np.ndarray
    penalty: float
    embedding: object
    runner_up: np.ndarray
    runner_up_penalty: float
    front_score: float
    axis_runner_up: np.ndarray | None
    axis_runner_up_penalty: float
    cues: dict
    votes: dict
    candidates: list
    seconds: float
    beat: float = np.inf
    snap: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    snap_degrees: float = 0.0
    yaws_tried: bool = True
    mirror_used: bool = False


@dataclasses.dataclass(eq=False)
class _Frame:
    """One frame: R, its penalty (inf when nothing fits, or not screened yet), embedding or None,
    the rotated graph and hints, the partial penalty where the screening beam died (None if it did
    not), and the search's lower bound (:func:`rigjax.search.prepare_search`): the beam's penalty
    and any rescue's are at least ``bound``, so a frame whose bound is above what it must beat is
    left unscreened (``screened`` False) without changing the outcome."""

    R: np.ndarray
    penalty: float
    embedding: object
    graph: object
    hints: object
    dead: float | None
    rescued: bool | str = False  # True, or "below" (only a penalty below a bound was looked for)
    bound: float = 0.0
    problem: object = None
    screened: bool = True


def _prepare(graph, reduced, weights, R, hints, params: OrientParams, embed_params) -> _Frame:
    """Frame ``R`` made ready for its screening search (table scored, bound known), not searched."""
    g = rotated_graph(graph, R)
    h = map_hints(hints, lambda p: rotate_points(p, R))
    pb = prepare_search(g, reduced, weights, beam_width=params.beam_width, hints=h, params=embed_params)
    return _Frame(R, np.inf, None, g, h, None, bound=pb.lower_bound, problem=pb, screened=False)


def _run_screen(f: _Frame, reduced, weights, params: OrientParams, embed_params) -> _Frame:
    """The screening beam search of a prepared frame (no exact fallback), in place."""
    if not f.screened:
        f.screened = True
        try:
            emb = discrete_embed(f.graph, reduced, weights, beam_width=params.beam_width, hints=f.hints,
                                 params=embed_params, fallback=False, problem=f.problem)
            f.penalty, f.embedding = float(emb.penalty), emb
        except EmbeddingError as e:
            f.dead = float(e.best_penalty or 0.0)
        if f.dead is None:  # a dead frame keeps its table for a rescue
            f.problem = None
    return f


def _screen(graph, reduced, weights, R, hints, params: OrientParams, embed_params) -> _Frame:
    """The screening beam search in frame ``R`` (no exact fallback)."""
    return _run_screen(_prepare(graph, reduced, weights, R, hints, params, embed_params), reduced, weights,
                       params, embed_params)


def _screen_until(frames, reduced, weights, params: OrientParams, embed_params, needed) -> None:
    """Screen ``frames`` in order of their bounds while a bound is below ``needed(frames)`` (the
    penalty a frame must beat to matter, from the frames screened so far)."""
    for f in sorted(frames, key=lambda f: f.bound):
        if f.screened:
            continue
        if not f.bound < needed(frames):
            break
        _run_screen(f, reduced, weights, params, embed_params)


def _rescue(f: _Frame, reduced, weights, params: OrientParams, embed_params, wanted=None) -> None:
    """Search a frame whose screening beam died again: the exact search in a small budget of
    ``rescue_max_expansions`` expanded states (no clock: the same frames at any load, unless the
    user sets ``[embedding] exact_time_limit``), then a wider beam (dev: each finds embeddings the
    other misses on some many-part characters). ``wanted``: only a penalty below it matters to
    the caller, so the exact search looks only below it and nothing else is kept (``rescued`` is
    then "below": a frame that must have an embedding, a side of the chosen pair, is rescued again
    in full)."""
    f.rescued = True if wanted is None or not np.isfinite(wanted) else "below"
    ep = default_options().embedding if embed_params is None else embed_params
    ep = dataclasses.replace(ep, exact_max_expansions=int(params.rescue_max_expansions))
    for width in (0, int(params.rescue_beam_width)):  # the exact search, then a wider beam
        try:
            emb = discrete_embed(f.graph, reduced, weights, beam_width=width, hints=f.hints, params=ep,
                                 fallback=False, problem=f.problem, wanted=wanted if width == 0 else None)
        except EmbeddingError:
            continue
        if f.rescued == "below" and not emb.penalty < wanted:
            break  # nothing the caller needs; a full rescue (if one is needed later) finds its own
        f.penalty, f.embedding = float(emb.penalty), emb
        f.problem = None
        return
    if f.rescued is True:
        f.problem = None


def _rescue_dead(frames, reduced, weights, params: OrientParams, embed_params, budget: list[int],
                 below: float = np.inf, needed=None) -> None:
    """Rescue (:func:`_rescue`) dead frames, lowest dead-end partial first, while the partial is
    below the best complete penalty (of ``frames`` and ``below``) and ``rescue_max_partial``;
    ``budget`` is a one-element counter of the rescues left. A frame whose bound is not below
    ``needed(frames)`` (as in :func:`_screen_until`) is passed over: its rescue could change
    nothing, so it spends no budget."""
    best = min([below, *(f.penalty for f in frames)])
    dead = sorted((f for f in frames if f.embedding is None and f.dead is not None and not f.rescued),
                  key=lambda f: f.dead)
    for f in dead:
        if budget[0] <= 0 or f.dead >= min(best, params.rescue_max_partial):
            break
        want = None if needed is None else needed(frames)
        if want is not None and not f.bound < want:
            continue
        budget[0] -= 1
        _rescue(f, reduced, weights, params, embed_params, wanted=want)
        best = min(best, f.penalty)


def _across(frames, mirror: MirrorPlane, params: OrientParams):
    """(inside, outside): the frames whose template x axis is within ``mirror_max_angle`` of the
    mirror plane's normal (searched first), and the others."""
    inside = [f for f in frames if mirror_angle(f.R, mirror.normal) <= params.mirror_max_angle]
    return inside, [f for f in frames if all(f is not i for i in inside)]


def _fits_below(frames, limit: float, reduced, weights, params: OrientParams, embed_params,
                budget: list[int]) -> bool:
    """Screen (and rescue) ``frames`` only where one could fit below ``limit``: whether one does
    (a frame off a mirror plane that overrules it, ``[orient] mirror_overrule``)."""
    _screen_until(frames, reduced, weights, params, embed_params, lambda fs: limit)
    _rescue_dead(frames, reduced, weights, params, embed_params, budget, below=limit,
                 needed=lambda fs: limit)
    return any(f.penalty < limit for f in frames)


def screen(graph, reduced, weights=None, *, hints=None, params: OrientParams | None = None,
           embed_params: EmbeddingParams | None = None):
    """The screening search in the frame as given (``[orient] beam_width``; a dead beam is rescued
    by the small exact search): the Embedding, or None when nothing fits."""
    params = default_options().orient if params is None else params
    f = _screen(graph, reduced, weights, np.eye(3), hints, params, embed_params)
    _rescue_dead([f], reduced, weights, params, embed_params, [1])
    return f.embedding


def cue_set(names, params: OrientParams | None = None):
    """The (name, scale) cues that apply to a template with these joint names."""
    params = default_options().orient if params is None else params
    names = set(names)
    if "lankle" in names and "rankle" in names:
        return tuple(params.human_cues.items())
    if {"tail", "shoulders", "hips"} <= names:
        return tuple(params.fourleg_cues.items())
    return (("penalty", 0.01),)


def front_votes(cues_a, pen_a, cues_b, pen_b, cueset) -> dict[str, float]:
    """Votes in (-1, 1) per cue for frame a over frame b (its 180-degree yaw partner)."""
    out = {}
    for k, s in cueset:
        if k == "penalty":
            d = pen_b - pen_a
            if not np.isfinite(d):
                d = np.inf if np.isfinite(pen_a) else -np.inf if np.isfinite(pen_b) else 0.0
        else:
            d = cues_a.get(k, 0.0) - cues_b.get(k, 0.0)
        out[k] = float(np.tanh(d / s))
    return out


def orient(graph, reduced, vertices, weights=None, *, hints=None, params: OrientParams | None = None,
           embed_params: EmbeddingParams | None = None, beat: float = np.inf,
           mirror: MirrorPlane | None = None) -> OrientResult:
    """Try the 24 axis-aligned frames (and yaws about the best up axis), pick the frame.

    Parameters
    ----------
    graph : rigjax.graph.Graph of the mesh as given (normalized); computed once, only its centres
        are rotated per frame (about the cube centre).
    reduced : rigjax.skeleton.ReducedSkeleton of the template.
    vertices : (V, 3) normalized mesh vertices (for the cues), same frame as ``graph``.
    weights : (9,) discrete weights (default the search's).
    hints : optional hints in the same normalized frame as ``graph`` (rotated with each frame).
    embed_params : ``[embedding]`` overrides for discrete_embed.
    beat : only penalties below this matter to the caller (e.g. another template's score plus the
        margins that template choice and the verdict look at): a frame whose search's lower bound
        is not below it is not searched, and rescues look only below it. The result is then exact
        below ``beat`` (``OrientResult.beat``); default inf: every frame that can matter is searched.
    mirror : the mesh's :func:`mirror_plane` (same frame as ``graph``), or None. When its residual
        is at most ``[orient] mirror_max_residual``, the 24 frames are first turned by the least
        rotation that puts its normal on a coordinate axis (``OrientResult.snap``; none below
        ``mirror_min_snap_degrees``); the frames whose x axis is within ``mirror_max_angle`` of
        the normal are searched first, and the others count only below ``mirror_overrule`` times
        the best of them (if one is, the plane is not used: no snap, all 24 frames and the yaws).
        With the plane used and the normal across the best frame's up axis no yaws are tried:
        the mirror fixes the turn about it.

    Up and body axes come from the discrete penalty (lowest of the 24 frames); front versus back
    (the frame versus its 180-degree yaw partner) from the cue votes (:func:`front_votes`).
    Raises rigjax.errors.EmbeddingError when no frame fits.
    """
    params = default_options().orient if params is None else params
    t0 = time.perf_counter()
    V = np.asarray(vertices, dtype=np.float64)
    names = reduced.full.names
    cache: dict = {}
    budget = [int(params.rescue_frames)]

    def get(R) -> _Frame:  # prepared (bound known), screened only on demand
        key = np.round(R, 9).tobytes()
        if key not in cache:
            cache[key] = _prepare(graph, reduced, weights, R, hints, params, embed_params)
        return cache[key]

    def run(R) -> _Frame:
        return _run_screen(get(R), reduced, weights, params, embed_params)

    def needed(fs) -> float:
        """The best frame and the best one with other axes (not its 180-degree partner) must be
        exact: a frame whose bound is not below the latter's penalty cannot change either."""
        done = sorted((f for f in fs if f.screened and np.isfinite(f.penalty)), key=lambda f: f.penalty)
        if not done:
            return beat
        P = yaw(180.0) @ done[0].R
        return min(beat, next((f.penalty for f in done[1:] if not same_rotation(f.R, P)), np.inf))

    clear = mirror is not None and mirror.residual <= params.mirror_max_residual
    S, snap_deg = np.eye(3), 0.0
    if clear:
        S, snap_deg = snap_to_axis(mirror.normal)
        if snap_deg < params.mirror_min_snap_degrees:
            S, snap_deg = np.eye(3), 0.0
    Rs = [Q @ S for Q in axis_rotations()]
    frames = [get(R) for R in Rs]
    use_mirror = False
    if clear:
        # A character's left/right lies across its mirror plane: the 8 frames that put the
        # template's x axis on its normal are searched first, and another frame wins only by
        # fitting far better (the plane of a flat figure can be its front/back one instead).
        inside, outside = _across(frames, mirror, params)
        _screen_until(inside, reduced, weights, params, embed_params, needed)
        _rescue_dead(inside, reduced, weights, params, embed_params, budget, needed=needed)
        limit = min(beat, params.mirror_overrule * min(f.penalty for f in inside))
        use_mirror = not _fits_below(outside, limit, reduced, weights, params, embed_params, budget)
        if use_mirror:
            frames = inside
        elif snap_deg:  # overruled: the snap came from the wrong plane
            S, snap_deg = np.eye(3), 0.0
            frames = [get(R) for R in axis_rotations()]
    _screen_until(frames, reduced, weights, params, embed_params, needed)
    _rescue_dead(frames, reduced, weights, params, embed_params, budget, needed=needed)
    best = min(frames, key=lambda f: f.penalty)
    if not np.isfinite(best.penalty):
        below = "" if not np.isfinite(beat) else f" with a penalty below {beat:.4g}"
        raise EmbeddingError(
            f"no frame fits the skeleton {reduced.full.name!r}{below} (24 axis frames tried)",
            joint=names[0], best_penalty=0.0 if not np.isfinite(beat) else float(beat))
    Q0 = best.R
    # The yaw is chosen for the pair (frame, its 180-degree partner) together, so that the cues
    # compare two exactly opposite frames. A yawed pair must win by the margin (on upright dev
    # characters small yaws often score a little lower without fitting better).
    yaws = params.yaw_degrees
    if use_mirror and abs((Q0 @ mirror.normal)[1]) < 0.5:  # the mirror's normal is across the up axis
        yaws = ()
    pairs = [(get(yaw(a) @ Q0), get(yaw(180.0 + a) @ Q0)) for a in (0.0, *yaws)]
    for f in pairs[0]:
        run(f.R)
    # A yawed frame whose bound is not below this cannot give a pair that wins by the margin.
    limit = min(beat, (1.0 - params.yaw_margin) * min(f.penalty for f in pairs[0]))
    _screen_until([f for p in pairs[1:] for f in p], reduced, weights, params, embed_params,
                  lambda fs: limit)
    _rescue_dead([f for p in pairs for f in p], reduced, weights, params, embed_params, budget,
                 below=best.penalty, needed=lambda fs: limit)
    pair_pen = [min(a.penalty, b.penalty) for a, b in pairs]
    k = int(np.argmin(pair_pen))
    if k and not pair_pen[k] < (1.0 - params.yaw_margin) * pair_pen[0]:
        k = 0
    sides = list(pairs[k])
    for f in sides:  # both sides are needed for the front/back cues
        run(f.R)
        if f.embedding is None and f.rescued is not True:
            _rescue(f, reduced, weights, params, embed_params)
    angles = (0.0, 180.0, *yaws, *(180.0 + a for a in yaws))
    family = [yaw(a) @ Q0 for a in angles]
    cueset = cue_set(names, params)
    cues = []
    for f in sides:
        cues.append(
            {} if f.embedding is None
            else frame_cues(names, f.embedding.joints, rotate_points(V, f.R), f.graph.centres, f.graph.radii)
        )
    votes = front_votes(cues[0], sides[0].penalty, cues[1], sides[1].penalty, cueset)
    score = float(sum(votes.values()))
    if sides[0].embedding is None or (sides[1].embedding is not None and score < 0):
        sides, cues, score = sides[::-1], cues[::-1], -score
        votes = {k: -v for k, v in votes.items()}
    others = [f for f in frames if not any(same_rotation(f.R, F) for F in family)]
    other = min(others, key=lambda f: f.penalty) if others else None
    return OrientResult(
        R=sides[0].R, penalty=float(sides[0].penalty), embedding=sides[0].embedding,
        runner_up=sides[1].R, runner_up_penalty=float(sides[1].penalty), front_score=score,
        axis_runner_up=None if other is None else other.R,
        axis_runner_up_penalty=np.inf if other is None else float(other.penalty),
        cues={"chosen": cues[0], "runner_up": cues[1]}, votes=votes,
        candidates=[(f.R, float(f.penalty)) for f in cache.values() if f.screened],
        seconds=time.perf_counter() - t0, beat=float(beat), snap=S, snap_degrees=snap_deg,
        yaws_tried=bool(yaws), mirror_used=use_mirror,
    )


# ----------------------------------------------------------------------------------------------
# Named rotations

def frame_rotation(up: str = "+y", forward: str = "+z") -> np.ndarray:
    """The rotation that maps a character whose up is ``up`` and which faces ``forward`` (signed
    axis names) to the template frame (up +y, facing +z): rig ``V @ R.T``."""
    u, f = axis_vector(up), axis_vector(forward)
    if abs(u @ f) > 0.5:
        raise ValueError(f"up {up!r} and forward {forward!r} must be different axes")
    left = np.cross(u, f)  # the template's +x = up x forward (y x z)
    src = np.stack([left, u, f])  # rows: the source directions of +x, +y, +z
    return src  # R @ left = e_x, R @ u = e_y, R @ f = e_z


def parse_rotation(specs) -> np.ndarray:
    """(3, 3) rotation from ``--rotate`` specs: each ``"ax,ay,az,degrees"`` (any axis) or
    ``"x,90"`` / ``"-y,90"``; a list applies them in order (the first spec first: the result is
    R_n ... R_2 R_1). ``None`` or an empty list gives the identity."""
    if specs is None:
        return np.eye(3)
    if isinstance(specs, str):
        specs = [specs]
    R = np.eye(3)
    for spec in specs:
        parts = [p.strip() for p in str(spec).replace(" ", ",").split(",") if p.strip()]
        try:
            if len(parts) == 4:
                axis = [float(p) for p in parts[:3]]
            elif len(parts) == 2:
                axis = axis_vector(parts[0])
            else:
                raise ValueError
            deg = float(parts[-1])
            if not np.isfinite(deg):
                raise ValueError
            R = axis_angle(axis, deg) @ R
        except ValueError:
            raise ValueError(
                f"bad rotation {spec!r}: use AX,AY,AZ,DEGREES (e.g. 0,1,0,-90) or AXIS,DEGREES (e.g. y,-90)"
            ) from None
    return R


def frame_check(graph, reduced, vertices, weights=None, *, embedding=None, hints=None,
                params: OrientParams | None = None, embed_params: EmbeddingParams | None = None,
                mirror: MirrorPlane | None = None) -> dict:
    """Check the frame the mesh is already in (a user's ``--rotate``, or none) for the verdict:
    ``{"front_score", "axis_gap", "flip_penalty", "best_other_R", "best_other_penalty",
    "mirror_angle"}``.

    front_score : cue votes of this frame over its 180-degree yaw partner (> 0: this frame).
    axis_gap : best penalty among the other axis frames minus this frame's penalty; with a
        ``mirror`` plane (:func:`mirror_plane` of ``vertices``) whose residual is at most
        ``[orient] mirror_max_residual``, only among the frames whose x axis is within
        ``mirror_max_angle`` of its normal (as :func:`orient` searches), and ``mirror_angle`` is
        this frame's (:func:`mirror_angle`); None without a clear plane, or when a frame off the
        plane (this one included) fits far better than those across it (``mirror_overrule``).
    ``embedding`` : this frame's discrete embedding if already computed (saves one search).
    Costs up to 24 + 1 discrete searches (no exact fallback); another frame whose search's lower
    bound is above the best other frame found is not searched."""
    params = default_options().orient if params is None else params

    V = np.asarray(vertices, dtype=np.float64)
    names = reduced.full.names

    budget = [int(params.rescue_frames)]

    def run(R) -> _Frame:
        return _screen(graph, reduced, weights, R, hints, params, embed_params)

    def least(fs) -> float:  # only the best of the other frames must be exact
        return min([f.penalty for f in fs if f.screened], default=np.inf)

    if embedding is None:
        here = run(np.eye(3))
        _rescue_dead([here], reduced, weights, params, embed_params, budget)
        embedding, g = here.embedding, here.graph
    else:
        g = graph
    pen = np.inf if embedding is None else float(embedding.penalty)
    F = yaw(180.0)
    flip = run(F)
    if flip.embedding is None and flip.rescued is not True:
        _rescue(flip, reduced, weights, params, embed_params)
    ca = {} if embedding is None else frame_cues(names, embedding.joints, V, g.centres, g.radii)
    cb = {} if flip.embedding is None else frame_cues(
        names, flip.embedding.joints, rotate_points(V, F), flip.graph.centres, flip.graph.radii)
    votes = front_votes(ca, pen, cb, flip.penalty, cue_set(names, params))
    clear = mirror is not None and mirror.residual <= params.mirror_max_residual
    others = [_prepare(graph, reduced, weights, Q, hints, params, embed_params)
              for Q in axis_rotations()[1:] if not same_rotation(Q, F)]
    if clear:  # as orient() searches: the frames across the plane, the others only far below them
        here_across = mirror_angle(np.eye(3), mirror.normal) <= params.mirror_max_angle
        inside, outside = _across(others, mirror, params)
        _screen_until(inside, reduced, weights, params, embed_params, least)
        _rescue_dead(inside, reduced, weights, params, embed_params, budget, below=pen, needed=least)
        ref = min([least(inside), *([pen, flip.penalty] if here_across else [])])
        limit = params.mirror_overrule * ref
        overruled = _fits_below(outside, limit, reduced, weights, params, embed_params, budget) or (
            not here_across and min(pen, flip.penalty) < limit)
        clear = not overruled
        if clear:
            others = inside
    _screen_until(others, reduced, weights, params, embed_params, least)
    # Only frames that might beat this one are worth rescuing.
    _rescue_dead(others, reduced, weights, params, embed_params, budget, below=pen, needed=least)
    ob = min(others, key=lambda f: f.penalty)
    return {"front_score": float(sum(votes.values())), "votes": votes, "axis_gap": float(ob.penalty - pen),
            "flip_penalty": float(flip.penalty), "best_other_R": ob.R,
            "best_other_penalty": float(ob.penalty),
            "mirror_angle": mirror_angle(np.eye(3), mirror.normal) if clear else None}
