"""Off-screen previews: shaded mesh plus skeleton, GIF/PNG output, weight maps.

:func:`rig_preview` (the ``preview.png`` of every rig folder) rasterizes every face with a numpy
z-buffer (2x supersampled), so a mesh of any size reads as a solid surface.

Coordinates are the rig's (y up, the character facing +z); they are shown with y vertical. The
mesh is a ``Poly3DCollection`` painted back to front (matplotlib's per-face depth sort, so small
overlaps can show through); the skeleton is drawn on top. Defaults come from
:class:`rigjax.params.PreviewParams` (``default_options().preview``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from . import deform
from ._x64 import float64
from .params import PreviewParams, default_options

__all__ = [
    "render_frames", "render_motion", "save_gif", "save_png", "weights_image", "bone_colors", "rasterize",
    "rig_preview",
]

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
    from matplotlib import colormaps  # matplotlib (0.7 s, 40 MiB) only where it draws: not for rig_preview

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
    # matplotlib (0.7 s, 40 MiB to import) only where it draws: a rig's preview.png does without it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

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


# --------------------------------------------------------------------------- z-buffer preview
def rasterize(
    points: np.ndarray, faces: np.ndarray, size: tuple[int, int], colors: np.ndarray, shade: np.ndarray,
    background=(1.0, 1.0, 1.0), chunk: int = 100_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw triangles with a z-buffer: the nearest face at each pixel centre (of faces at the
    same depth, the last), whatever ``chunk`` is.

    Parameters
    ----------
    points : (N, 3) pixel coordinates: x right, y down, and depth (larger is nearer).
    faces : (F, 3) indices. size : (width, height) pixels.
    colors : (N, 3) RGB in [0, 1] per point (interpolated across each face).
    shade : (F,) brightness factor per face.
    chunk : candidate pixels handled at once (about 100 bytes each), and half the pixels of a
        band of rows drawn at once (about 40 bytes each): the memory bound.

    Returns
    -------
    image : (height, width, 3) float RGB. face : (height * width,) int64, the face drawn at each
        pixel (-1: background).
    """
    W, H = int(size[0]), int(size[1])
    P = np.asarray(points, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    tri = P[F]  # (F, 3, 3)
    lo = np.floor(tri[..., :2].min(1) - 0.5).astype(np.int64) + 1  # first pixel centre inside
    hi = np.floor(tri[..., :2].max(1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [W - 1, H - 1])
    (x0, y0), (x1, y1), (x2, y2) = (tri[:, k, :2].T for k in range(3))
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    drawable = (hi[:, 0] >= lo[:, 0]) & (np.abs(area) > 1e-12)
    nx = hi[:, 0] - lo[:, 0] + 1
    C, S = np.asarray(colors, float), np.asarray(shade, float)
    img = np.empty((W * H, 3))
    img[:] = np.asarray(background, float)
    fbuf = np.full(W * H, -1, np.int64)
    rows = max(1, min(H, 2 * chunk // max(W, 1)))
    for r0 in range(0, H, rows):  # bands of rows, each with its own buffers (memory)
        r1 = min(H, r0 + rows)
        ylo, yhi = np.maximum(lo[:, 1], r0), np.minimum(hi[:, 1], r1 - 1)
        live = np.flatnonzero(drawable & (yhi >= ylo))
        counts = nx[live] * (yhi[live] - ylo[live] + 1)
        zbuf = np.full((r1 - r0) * W, -np.inf)
        fb = np.full((r1 - r0) * W, -1, np.int64)
        bary = np.zeros(((r1 - r0) * W, 3))
        ends = np.cumsum(counts)
        start = 0
        while start < len(live):
            stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + chunk, "right"))
            stop = max(stop, start + 1)
            fs, c = live[start:stop], counts[start:stop]
            f = np.repeat(fs, c)
            local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
            px = lo[f, 0] + local % nx[f]
            py = ylo[f] + local // nx[f]
            cx, cy = px + 0.5, py + 0.5
            b1 = ((cx - x0[f]) * (y2[f] - y0[f]) - (x2[f] - x0[f]) * (cy - y0[f])) / area[f]
            b2 = ((x1[f] - x0[f]) * (cy - y0[f]) - (cx - x0[f]) * (y1[f] - y0[f])) / area[f]
            b0 = 1.0 - b1 - b2
            inside = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9)
            f, px, py, b0, b1, b2 = f[inside], px[inside], py[inside], b0[inside], b1[inside], b2[inside]
            z = b0 * tri[f, 0, 2] + b1 * tri[f, 1, 2] + b2 * tri[f, 2, 2]
            pix = (py - r0) * W + px
            near = z >= zbuf[pix]  # a tie goes to the later face, as within a chunk: chunks do not matter
            order = np.flatnonzero(near)[np.argsort(z[near], kind="stable")]
            # far to near: with repeated pixels numpy's assignment keeps the last (nearest) value
            zbuf[pix[order]] = z[order]
            fb[pix[order]] = f[order]
            bary[pix[order]] = np.stack([b0[order], b1[order], b2[order]], 1)
            start = stop
        hit = np.flatnonzero(fb >= 0)
        fh = fb[hit]
        Fh, B = F[fh], bary[hit]
        col = B[:, 0, None] * C[Fh[:, 0]]  # corner by corner: no (pixels, 3, 3) temporary
        col += B[:, 1, None] * C[Fh[:, 1]]
        col += B[:, 2, None] * C[Fh[:, 2]]
        img[r0 * W + hit] = np.clip(col * S[fh, None], 0.0, 1.0)
        fbuf[r0 * W:r1 * W] = fb
    return img.reshape(H, W, 3), fbuf


def _palette(n: int) -> np.ndarray:
    """(n, 3) RGB bone colours, neighbours in the list far apart in hue (golden-ratio steps)."""
    h = (np.arange(n) * 0.618034) % 1.0
    k = np.stack([(5 + h * 6) % 6, (3 + h * 6) % 6, (1 + h * 6) % 6], 1)
    s, v = 0.55, 0.95
    return v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1)


def rig_preview(
    path: str | Path | None,
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    parents,
    weights: np.ndarray,
    *,
    rotation: np.ndarray | None = None,
    params: PreviewParams | None = None,
) -> np.ndarray:
    """Front and side views of a rig: every face shaded, coloured by its skin weights (each bone
    a colour, blended by weight), with the skeleton drawn over it in its bones' colours.

    Parameters
    ----------
    path : PNG to write, or None.
    vertices : (V, 3), faces : (F, 3), joints : (J, 3), parents : (J,), weights : (V, J-1) bone
        weights (bone b = joint b+1 to its parent).
    rotation : (3, 3) R taking these coordinates to the template frame (y up, the character
        facing +z): points are drawn as ``p @ R.T``; default identity.
    params : PreviewParams (``size`` is each view's size), default ``default_options().preview``.

    The front view looks at the character's front (its left, +x, on the image's right); the side
    view looks at its left side (its front to the image's left). Returns (H, W, 3) uint8.
    """
    prm = default_options().preview if params is None else params
    W, H = (int(x) for x in prm.size)
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    V = np.asarray(vertices, dtype=np.float64) @ R.T
    Jp = np.asarray(joints, dtype=np.float64) @ R.T
    F = np.asarray(faces, dtype=np.int64)
    w = np.asarray(weights, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    pal = _palette(w.shape[1])
    vcol = 0.15 + 0.85 * (w / np.maximum(w.sum(1, keepdims=True), 1e-12)) @ pal
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    pts = np.concatenate([V, Jp])
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    ss = 2  # supersampling
    scale = 0.9 * min(W, H) * ss / max(float((hi - lo).max()), 1e-12)
    # (screen x axis, depth axis) per view; screen y is -y (up is up)
    views = [("front", np.array([1.0, 0, 0]), np.array([0, 0, 1.0])), ("left side", np.array([0, 0, -1.0]),
             np.array([1.0, 0, 0]))]
    panels = []
    try:
        font = ImageFont.load_default(size=13)
    except (TypeError, OSError):  # an old Pillow or no FreeType: the bitmap font
        font = ImageFont.load_default()
    for title, ax, depth in views:
        def screen(p, ax=ax, depth=depth):
            q = p - centre
            return np.stack([q @ ax * scale + W * ss / 2, -q[:, 1] * scale + H * ss / 2, q @ depth], 1)

        light = depth + np.array([0.0, 0.5, 0.0]) + 0.3 * ax
        light /= np.linalg.norm(light)
        shade = 0.35 + 0.65 * np.abs(n @ light)
        img, _ = rasterize(screen(V), F, (W * ss, H * ss), vcol, shade)
        img *= 255  # in place: no float temporaries of the supersampled image
        np.round(img, out=img)
        im = Image.fromarray(img.astype(np.uint8)).resize((W, H), Image.Resampling.BOX)
        draw = ImageDraw.Draw(im)
        pj = screen(Jp)[:, :2] / ss
        for j in range(1, len(par)):
            a, b = tuple(pj[par[j]]), tuple(pj[j])
            draw.line([a, b], fill=(0, 0, 0), width=5)
            draw.line([a, b], fill=tuple(int(255 * c * 0.8) for c in pal[j - 1]), width=3)
        for x, y in pj:
            draw.ellipse([x - 3.5, y - 3.5, x + 3.5, y + 3.5], fill=(255, 255, 255), outline=(0, 0, 0))
        draw.text((8, 6), title, fill=(0, 0, 0), font=font)
        if title == "front":  # which side is which, as the glTF names say (.L at +x)
            draw.text((W - 60, 6), "L (+x)", fill=(0, 0, 0), font=font)
            draw.text((8, 22), "R (-x)", fill=(0, 0, 0), font=font)
        panels.append(np.asarray(im))
    out = np.concatenate([panels[0], np.full((H, 2, 3), 160, np.uint8), panels[1]], axis=1)
    if path is not None:
        save_png(path, out)
    return out
