"""Off-screen previews with matplotlib (Agg): shaded mesh plus skeleton, GIF/PNG output, weight maps.

Coordinates are the rig's (y up, the character facing +z); they are shown with y vertical. The
mesh is a ``Poly3DCollection`` painted back to front (matplotlib's per-face depth sort, so small
overlaps can show through); the skeleton is drawn on top. Defaults come from
:class:`rigjax.params.PreviewParams` (``default_options().preview``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
from PIL import Image

from . import deform
from ._x64 import float64
from .params import PreviewParams, default_options

__all__ = ["render_frames", "render_motion", "save_gif", "save_png", "weights_image", "bone_colors"]

_BASE = np.array([0.72, 0.76, 0.84])


def _to_plot(p: np.ndarray) -> np.ndarray:
    """Rig (x, y, z) -> plot (x, -z, y): y becomes matplotlib's vertical axis (a proper rotation)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


def _camera(elev: float, azim: float) -> np.ndarray:
    """Unit vector towards the camera, in rig coordinates."""
    e, a = np.radians(elev), np.radians(azim)
    X, Y, Z = np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)
    return np.array([X, Z, -Y])


def bone_colors(n: int) -> np.ndarray:
    """(n, 3) distinct RGB colours in [0, 1] (tab20, repeating)."""
    cmap = colormaps["tab20"]
    return np.array([cmap(i % 20)[:3] for i in range(n)])


def render_frames(
    vertices_per_frame: np.ndarray,
    faces: np.ndarray,
    joints_per_frame: np.ndarray | None = None,
    parents=None,
    *,
    face_colors: np.ndarray | None = None,
    size: tuple[int, int] | None = None,
    view: tuple[float, float] | None = None,
    max_faces: int | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    follow: bool = False,
    params: PreviewParams | None = None,
) -> list[np.ndarray]:
    """Render frames of a (posed) mesh and skeleton.

    Parameters
    ----------
    vertices_per_frame : (T, V, 3) or (V, 3) vertices.
    faces : (F, 3) triangles; at most ``max_faces`` of them (a fixed random subset) are drawn.
    joints_per_frame : (T, J, 3) or (J, 3) joints, drawn as bones to ``parents`` (J,), or None.
    face_colors : (F, 3) RGB in [0, 1] (default a light grey-blue), shaded by the light.
    size : (width, height) pixels. view : (elevation, azimuth) degrees of matplotlib's camera
        (azimuth -90 looks at the character's front).
    bounds : (lo (3,), hi (3,)) region to show; default all frames' extent (so the camera is fixed).
    follow : keep the camera's size but centre each frame horizontally on its own vertices (for
        motions that travel).
    params : PreviewParams (default ``default_options().preview``): the defaults of ``size``,
        ``view`` and ``max_faces``.

    Returns
    -------
    list of T (height, width, 3) uint8 RGB images.
    """
    prm = default_options().preview if params is None else params
    size = tuple(prm.size if size is None else size)
    elev, azim = prm.view if view is None else view
    max_faces = int(prm.max_faces if max_faces is None else max_faces)
    dpi = 100
    V = np.asarray(vertices_per_frame, dtype=np.float64)
    if V.ndim == 2:
        V = V[None]
    F = np.asarray(faces, dtype=np.int64)
    Jp = None
    if joints_per_frame is not None:
        Jp = np.asarray(joints_per_frame, dtype=np.float64)
        if Jp.ndim == 2:
            Jp = np.broadcast_to(Jp, (len(V),) + Jp.shape)
        par = np.asarray(parents, dtype=np.int64).reshape(-1)
        bones = np.array([(j, p) for j, p in enumerate(par) if p >= 0], dtype=np.int64).reshape(-1, 2)
    colors = np.broadcast_to(_BASE, F.shape) if face_colors is None else np.asarray(face_colors, float)[:, :3]
    if len(F) > max_faces:
        keep = np.sort(np.random.default_rng(0).choice(len(F), max_faces, replace=False))
        F, colors = F[keep], colors[keep]
    if bounds is None:
        pts = V.reshape(-1, 3) if Jp is None else np.concatenate([V.reshape(-1, 3), Jp.reshape(-1, 3)])
        lo, hi = pts.min(0), pts.max(0)
    else:
        lo, hi = (np.asarray(b, float) for b in bounds)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-9) * 1.05
    if follow:
        ext = V.max(1) - V.min(1)  # (T, 3) per-frame extent
        half = max(float(ext.max()) / 2, 1e-9) * 1.15
    light = _camera(elev, azim) + np.array([0.0, 0.6, 0.0])
    light /= np.linalg.norm(light)

    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    out = []
    for t in range(len(V)):
        fig.clear()
        ax = fig.add_axes((0, 0, 1, 1), projection="3d", computed_zorder=False)
        ax.set_axis_off()
        ax.view_init(elev=elev, azim=azim)
        c = _to_plot(centre)
        if follow:
            mid = (V[t].min(0) + V[t].max(0)) / 2
            c = _to_plot(np.array([mid[0], centre[1], mid[2]]))
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_box_aspect((1, 1, 1), zoom=1.4)
        tri = V[t][F]  # (F, 3, 3)
        if len(F):
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
            shade = 0.35 + 0.65 * np.abs(n @ light)
            poly = Poly3DCollection(_to_plot(tri), linewidths=0, zorder=1)
            poly.set_facecolor(np.clip(colors * shade[:, None], 0, 1))
            poly.set_edgecolor("none")
            ax.add_collection3d(poly)
        if Jp is not None and len(bones):
            seg = _to_plot(np.stack([Jp[t][bones[:, 0]], Jp[t][bones[:, 1]]], 1))
            ax.add_collection3d(Line3DCollection(seg, colors="crimson", linewidths=2.0, zorder=3))
            pj = _to_plot(Jp[t])
            ax.scatter(pj[:, 0], pj[:, 1], pj[:, 2], s=8, c="black", depthshade=False, zorder=4)
        canvas.draw()
        out.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return out


def weights_image(
    vertices: np.ndarray,
    faces: np.ndarray,
    weights: np.ndarray,
    joints: np.ndarray | None = None,
    parents=None,
    *,
    mode: str = "dominant",
    **options,
) -> np.ndarray:
    """One image of the rest mesh coloured by skin weights.

    ``weights`` (V, B): ``mode="dominant"`` colours each face by the bone with the largest mean
    weight over its corners; ``"blend"`` mixes the bone colours by those weights. ``joints`` (J, 3)
    and ``parents`` draw the skeleton; ``options`` go to :func:`render_frames`. Returns (H, W, 3) uint8.
    """
    w = np.asarray(weights, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fw = w[f].mean(1)  # (F, B)
    pal = bone_colors(w.shape[1])
    if mode == "dominant":
        col = pal[np.argmax(fw, axis=1)]
    elif mode == "blend":
        col = (fw @ pal) / np.maximum(fw.sum(1, keepdims=True), 1e-12)
    else:
        raise ValueError(f"mode must be 'dominant' or 'blend', got {mode!r}")
    return render_frames(vertices, f, joints, parents, face_colors=col, **options)[0]


@float64
def render_motion(vertices, faces, weights, motion, *, step: int = 4, method: str = "lbs", **options):
    """Pose a rig with a :class:`rigjax.motion.Motion` every ``step`` frames and render it.

    ``weights`` (V, J-1) bone weights; ``method`` ``"lbs"`` or ``"dqs"``; ``options`` (``params``
    included) go to :func:`render_frames` (``follow`` defaults to True here). Returns (frames, fps).
    """
    options.setdefault("follow", True)
    sl = motion.slice(0, None, step)
    tr, pos = deform.pose_bones(sl.rotations, sl.rest_joints, sl.parents, sl.root_translation)
    skin = {"lbs": deform.lbs, "dqs": deform.dqs}[method]
    verts = np.asarray(skin(np.asarray(vertices, float), np.asarray(weights, float), tr))
    return render_frames(verts, faces, np.asarray(pos), sl.parents, **options), sl.fps


def save_gif(path: str | Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write an animated GIF (looping) of RGB frames at ``fps`` frames per second."""
    path = Path(path)
    if not frames:
        raise ValueError("no frames to save")
    ims = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    duration = max(int(round(1000.0 / float(fps))), 20)
    ims[0].save(path, save_all=True, append_images=ims[1:], duration=duration, loop=0, disposal=1)
    return path


def save_png(path: str | Path, frame: np.ndarray) -> Path:
    """Write one RGB frame as PNG."""
    path = Path(path)
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(path)
    return path
