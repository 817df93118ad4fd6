"""Interactive 3D view of a rig for notebooks and web pages (plotly; ``pip install rigjax[view]``).

:func:`view_rig` returns a plotly ``Figure``: the shaded mesh coloured by skin weight (each face
by its dominant bone, or every vertex by the weight of one chosen bone), the skeleton's bones as
lines and its joints as markers named on hover. It shows inline in Jupyter (``fig`` or
``fig.show()``). :func:`write_html` writes a page that stands alone and works offline (plotly.js,
about 5 MB, inside it).

The mesh is see-through (``opacity``) so the skeleton inside shows. Meshes with more than
``decimate_to`` faces are drawn from a copy simplified by vertex clustering (:func:`decimate`);
the weights of a cluster are its vertices' mean. Coordinates are the template frame (y up, the
character facing +z, its left at +x), as in ``preview.png``; hover gives joints in input units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from .errors import RigError
from .io.gltf import side_names
from .preview import _palette

__all__ = ["decimate", "view_rig", "write_html"]

DECIMATE_TO = 20_000  # faces drawn at most: a few 100 kB of figure data, smooth to turn in a browser


def decimate(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int, values: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Simplify a triangle mesh to at most ``max_faces`` faces by vertex clustering.

    The vertices are grouped by the cells of a cubic grid (the finest grid, found by bisection on
    its resolution, whose result has at most ``max_faces`` faces); each cell becomes one vertex at
    its members' mean, faces that collapse or repeat are dropped. Robust for any triangle soup
    (several parts, holes, non-manifold edges), unlike edge collapse.

    Parameters
    ----------
    vertices : (V, 3). faces : (F, 3) indices. max_faces : the face budget (>= 1).
    values : optional (V, ...) per-vertex data (e.g. skin weights), averaged per cell.

    Returns
    -------
    vertices (V', 3), faces (F', 3) with F' <= max_faces, values (V', ...) or None. A mesh
    within budget comes back unchanged.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if max_faces < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    if len(F) <= max_faces:
        return V, F, values
    lo = V.min(0)
    span = max(float(np.ptp(V, axis=0).max()), 1e-12)

    def cluster(n: int):
        cell = np.minimum(((V - lo) / span * n).astype(np.int64), n - 1)
        key = (cell[:, 0] * (n + 1) + cell[:, 1]) * (n + 1) + cell[:, 2]
        _, label = np.unique(key, return_inverse=True)
        G = label.reshape(-1)[F]
        G = G[(G[:, 0] != G[:, 1]) & (G[:, 1] != G[:, 2]) & (G[:, 0] != G[:, 2])]
        S, L = np.sort(G, axis=1), int(label.max()) + 1
        if L < 2**20:  # one int64 key per face: a 1-D unique, much faster than rows
            _, first = np.unique((S[:, 0] * L + S[:, 1]) * L + S[:, 2], return_index=True)
        else:
            _, first = np.unique(S, axis=0, return_index=True)
        return label.reshape(-1), G[np.sort(first)]

    best = None
    a, b = 1, max(2, int(np.ceil(np.sqrt(len(F)) * 4)))  # b: fine enough to keep about every face
    while b - a > 1:
        n = (a + b) // 2
        label, G = cluster(n)
        if len(G) <= max_faces:
            a, best = n, (label, G)
        else:
            b = n
    if best is None:
        best = cluster(1)
    label, G = best
    count = np.bincount(label).astype(np.float64)
    Vc = np.stack([np.bincount(label, V[:, c]) for c in range(3)], 1) / count[:, None]
    vals = None
    if values is not None:
        X = np.asarray(values, dtype=np.float64)
        flat = X.reshape(len(X), -1)
        vals = np.stack([np.bincount(label, flat[:, c], len(count)) for c in range(flat.shape[1])], 1)
        vals = (vals / count[:, None]).reshape((len(count),) + X.shape[1:])
    used = np.unique(G)  # drop the clusters no face uses
    remap = np.full(len(Vc), -1, np.int64)
    remap[used] = np.arange(len(used))
    return Vc[used], remap[G], None if vals is None else vals[used]


def _bone_index(weights_of, names, side) -> int:
    """The bone (column of the weights) named by a joint (its child end) or given as an index."""
    n_bones = len(names) - 1
    if isinstance(weights_of, int | np.integer) and not isinstance(weights_of, bool):
        if not 0 <= int(weights_of) < n_bones:
            raise RigError(f"weights_of: bone index must be 0..{n_bones - 1}, got {weights_of}")
        return int(weights_of)
    name = str(weights_of)
    for table in (names, side):
        if name in table[1:]:
            return list(table).index(name) - 1
    raise RigError(
        f"weights_of: no bone ends at a joint named {name!r} (a bone is named by its child joint: "
        f"{', '.join(names[1:])})"
    )


def _rgb(c) -> str:
    r, g, b = (int(round(255 * float(x))) for x in c[:3])
    return f"rgb({r},{g},{b})"


def view_rig(
    rig,
    *,
    weights_of: str | int | None = None,
    decimate_to: int = DECIMATE_TO,
    skeleton: bool = True,
    opacity: float = 0.55,
    width: int | None = None,
    height: int = 600,
) -> go.Figure:
    """An interactive 3D figure of a rig.

    Parameters
    ----------
    rig : a :class:`rigjax.Rig` (or anything with ``vertices`` (V, 3), ``mesh.faces`` (F, 3),
        ``joints`` (J, 3), ``parents`` (J,), ``names`` (J,), ``weights`` (V, J-1),
        ``skeleton.positions`` and ``report``).
    weights_of : None colours each face by its dominant bone (the colours of ``preview.png``); a
        joint name (the template's, e.g. ``"lhand"``, or the glTF side name, ``"hand.R"``) or a
        bone index colours every vertex by the weight of the bone ending at that joint (0..1).
    decimate_to : faces drawn at most; a bigger mesh is drawn from a copy simplified by vertex
        clustering (:func:`decimate`).
    skeleton : draw the bones (lines) and joints (markers, name and input position on hover).
    opacity : of the mesh, so that the skeleton inside shows (1: opaque).
    width, height : pixels (width None: the notebook's width).

    Returns a ``plotly.graph_objects.Figure``.
    """
    V = np.asarray(rig.vertices, dtype=np.float64)
    F = np.asarray(rig.mesh.faces, dtype=np.int64)
    joints = np.asarray(rig.joints, dtype=np.float64)
    par = np.asarray(rig.parents, dtype=np.int64).reshape(-1)
    names = [str(n) for n in rig.names]
    w = np.asarray(rig.weights, dtype=np.float64)
    if w.shape != (len(V), len(par) - 1):
        raise RigError(f"weights must be ({len(V)}, {len(par) - 1}), got {w.shape}")
    side = side_names(names, rig.skeleton.positions)
    R = np.asarray((getattr(rig, "report", None) or {}).get("rotation", np.eye(3)), dtype=np.float64)
    bone = None if weights_of is None else _bone_index(weights_of, names, side)

    Vd, Fd, wd = decimate(V @ R.T, F, int(decimate_to), w)
    P = Vd.astype(np.float32)
    mesh = dict(
        x=P[:, 0], y=P[:, 1], z=P[:, 2], i=Fd[:, 0].astype(np.int32), j=Fd[:, 1].astype(np.int32),
        k=Fd[:, 2].astype(np.int32), opacity=float(opacity), flatshading=False, name="mesh",
        lighting=dict(ambient=0.6, diffuse=0.6, specular=0.15, roughness=0.6, fresnel=0.1),
        lightposition=dict(x=2e4, y=5e4, z=1e5),
    )
    if bone is None:
        n = w.shape[1]
        pal = _palette(n)
        dominant = np.argmax(wd[Fd].mean(1), axis=1)  # per face, as preview.weights_image
        # a stepped scale: value b + 0.5 (bone b, mid-step) -> its colour, one colour per face
        scale = [[s, _rgb(pal[b])] for b in range(n) for s in (b / n, (b + 1) / n)]
        mesh.update(
            intensity=(dominant + 0.5).astype(np.float32), intensitymode="cell", colorscale=scale,
            cmin=0.0, cmax=n, showscale=False, hoverinfo="skip",
        )
        title = "skin weights: dominant bone per face"
    else:
        mesh.update(
            intensity=wd[:, bone].astype(np.float32), intensitymode="vertex", colorscale="Viridis",
            cmin=0.0, cmax=1.0, colorbar=dict(title=dict(text="weight"), len=0.6),
            hovertemplate="weight %{intensity:.2f}<extra></extra>",
        )
        title = f"skin weight of bone {names[par[bone + 1]]} -> {names[bone + 1]} ({side[bone + 1]})"
    traces = [go.Mesh3d(**mesh)]
    if skeleton:
        Jp = (joints @ R.T).astype(np.float32)
        seg = np.full((3 * (len(par) - 1), 3), np.nan, np.float32)  # NaN rows break the line
        seg[0::3], seg[1::3] = Jp[par[1:]], Jp[1:]
        traces.append(go.Scatter3d(
            x=seg[:, 0], y=seg[:, 1], z=seg[:, 2], mode="lines", name="bones", hoverinfo="skip",
            line=dict(color="rgb(20,20,20)", width=6),
        ))
        label = [n if s == n else f"{n} ({s})" for n, s in zip(names, side)]
        traces.append(go.Scatter3d(
            x=Jp[:, 0], y=Jp[:, 1], z=Jp[:, 2], mode="markers", name="joints", text=label,
            customdata=joints, marker=dict(size=4, color="white", line=dict(color="black", width=2)),
            hovertemplate="%{text}<br>(%{customdata[0]:.4g}, %{customdata[1]:.4g}, %{customdata[2]:.4g})"
            "<extra></extra>",
        ))
    fig = go.Figure(traces)
    # fixed ranges (mesh and joints, 2 % margin): the view is the same with or without the skeleton
    pts = np.concatenate([Vd, joints @ R.T])
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.02 * max(float((hi - lo).max()), 1e-12)
    lo, hi = lo - pad, hi + pad
    ratio = (hi - lo) / (hi - lo).max()
    axes = {
        f"{c}axis": dict(visible=False, showbackground=False, range=[float(lo[k]), float(hi[k])])
        for k, c in enumerate("xyz")
    }
    fig.update_layout(
        title=dict(text=title, font=dict(size=13)), width=width, height=height, showlegend=False,
        margin=dict(l=0, r=0, t=30, b=0), paper_bgcolor="white",
        scene=dict(
            **axes, aspectmode="manual", aspectratio=dict(x=ratio[0], y=ratio[1], z=ratio[2]),
            camera=dict(up=dict(x=0, y=1, z=0), eye=dict(x=0.4, y=0.2, z=1.3)),  # the front, from its left
        ),
    )
    return fig


def write_html(rig, path: str | Path, **options) -> Path:
    """Write :func:`view_rig` (``options`` go to it) as one HTML page that works offline
    (plotly.js inside, about 5 MB). Returns the path."""
    path = Path(path)
    fig = view_rig(rig, **options)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.write_html(path, include_plotlyjs=True, full_html=True)
    return path
