"""The interactive 3D view: the figure's content, decimation, the offline page, and screenshots of
the figure taken in headless Chromium (kaleido 0.2.1 ships one) that show the mesh, its weight
colours and the skeleton where they belong."""

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rigjax.errors import RigError
from rigjax.geometry import point_segment_distances
from rigjax.pipeline import Rig
from rigjax.procedural import make_biped
from rigjax.skeleton import load_skeleton

plotly = pytest.importorskip("plotly")  # the optional [view] extra
from rigjax import view  # noqa: E402  (needs plotly)

SIZE = 400


@pytest.fixture(scope="module")
def biped_rig():
    """The procedural biped with its true joints and sharp nearest-bone weights (no pipeline run)."""
    c = make_biped(seed=1)
    m = c.to_mesh()
    sk = load_skeleton("human")
    par = np.asarray(sk.parents)
    d = point_segment_distances(m.input_vertices, c.joints[par[1:]], c.joints[1:])
    w = np.exp(-(d - d.min(1, keepdims=True)) * 60.0)
    return Rig(m, sk, c.joints, w / w.sum(1, keepdims=True), {})


@pytest.fixture(scope="module")
def scope():
    kaleido = pytest.importorskip("kaleido.scopes.plotly")
    js = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"  # offline: plotly's own copy
    return kaleido.PlotlyScope(plotlyjs=str(js), mathjax=False)


def _shot(scope, fig) -> np.ndarray:
    """(SIZE, SIZE, 3) int RGB screenshot, front view in orthographic projection, no title."""
    fig.update_layout(
        title=None, margin=dict(l=0, r=0, t=0, b=0),
        scene_camera=dict(
            projection=dict(type="orthographic"), eye=dict(x=0, y=0, z=1.3), up=dict(x=0, y=1, z=0)
        ),
    )
    png = scope.transform(fig.to_dict(), format="png", width=SIZE, height=SIZE)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _to_pixels(mesh_px: np.ndarray, rig) -> np.ndarray:
    """(J, 2) joint pixel positions (col, row), from the mesh's pixel box in a front shot (x right,
    y up; orthographic, so the box spans the vertices' x and y range)."""
    rows, cols = np.nonzero(mesh_px)
    V = rig.vertices
    lo, hi = V.min(0), V.max(0)
    u = (rig.joints[:, 0] - lo[0]) / (hi[0] - lo[0]) * (cols.max() - cols.min()) + cols.min()
    v = rows.max() - (rig.joints[:, 1] - lo[1]) / (hi[1] - lo[1]) * (rows.max() - rows.min())
    return np.stack([u, v], 1)


def test_decimate_keeps_the_shape_and_averages_values():
    # a fine sphere: clustering must stay on it and carry per-vertex data
    u, v = np.meshgrid(
        np.linspace(0, np.pi, 120), np.linspace(0, 2 * np.pi, 240, endpoint=False), indexing="ij"
    )
    P = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    n_u, n_v = u.shape
    idx = np.arange(n_u * n_v).reshape(n_u, n_v)
    a, b = idx[:-1], np.roll(idx, -1, 1)[:-1]
    c, d = idx[1:], np.roll(idx, -1, 1)[1:]
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    vals = np.stack([P[:, 1] > 0, P[:, 1] <= 0], 1).astype(float)  # two "bones"
    Vd, Fd, wd = view.decimate(P, F, 2000, vals)
    assert 500 < len(Fd) <= 2000 < len(F)
    assert Fd.min() >= 0 and Fd.max() < len(Vd) and len(np.unique(Fd)) == len(Vd)
    r = np.linalg.norm(Vd, axis=1)
    assert np.all(r > 0.9) and np.all(r < 1.0 + 1e-9)  # cluster means lie just inside the unit sphere
    np.testing.assert_allclose(wd.sum(1), 1.0)
    top = Vd[:, 1] > 0.2
    assert np.all(wd[top, 0] == 1.0) and np.all(wd[Vd[:, 1] < -0.2, 1] == 1.0)
    same = view.decimate(P, F, len(F))
    assert same[0] is not None and len(same[1]) == len(F)


def test_figure_holds_mesh_weights_and_skeleton(biped_rig):
    r = biped_rig
    fig = view.view_rig(r, weights_of="lhand")
    mesh, bones, joints = fig.data
    assert (mesh.type, bones.type, joints.type) == ("mesh3d", "scatter3d", "scatter3d")
    assert len(mesh.i) == len(r.mesh.faces)  # small mesh: drawn whole
    b = list(r.names).index("lhand") - 1
    np.testing.assert_allclose(np.asarray(mesh.intensity), r.weights[:, b], atol=1e-6)
    np.testing.assert_allclose(np.stack([mesh.x, mesh.y, mesh.z], 1), r.vertices, atol=1e-6)
    seg = np.stack([bones.x, bones.y, bones.z], 1).reshape(-1, 3, 3)
    par = r.parents
    np.testing.assert_allclose(seg[:, 0], r.joints[par[1:]], atol=1e-6)
    np.testing.assert_allclose(seg[:, 1], r.joints[1:], atol=1e-6)
    assert np.all(np.isnan(seg[:, 2]))
    assert "lhand (hand.R)" in joints.text  # template l* at -x: the character's right
    same = view.view_rig(r, weights_of="hand.R")
    np.testing.assert_array_equal(np.asarray(same.data[0].intensity), np.asarray(mesh.intensity))
    dom = view.view_rig(r, decimate_to=1000, skeleton=False)
    assert len(dom.data) == 1 and len(dom.data[0].i) <= 1000
    assert dom.data[0].intensitymode == "cell"
    with pytest.raises(RigError, match="no bone ends"):
        view.view_rig(r, weights_of="tail")
    with pytest.raises(RigError, match="bone index"):
        view.view_rig(r, weights_of=len(r.names) - 1)


def test_html_page_is_self_contained(biped_rig, tmp_path):
    p = view.write_html(biped_rig, tmp_path / "sub" / "view.html", decimate_to=500)
    text = p.read_text()
    assert p.stat().st_size > 1_000_000  # plotly.js inside
    assert "<script src=" not in text and "plotly.js v" in text  # no external script: works offline
    assert '"type":"mesh3d"' in text.replace(" ", "") and "lhand (hand.R)" in text


def test_screenshot_shows_weights_where_the_bone_is(biped_rig, scope):
    r = biped_rig
    fig = view.view_rig(r, weights_of="lhand", skeleton=False, opacity=1.0)
    img = _shot(scope, fig.update_traces(showscale=False))  # no colour bar: only the mesh is inked
    mesh_px = np.abs(img - 255).sum(-1) > 30
    assert 0.04 < mesh_px.mean() < 0.6, mesh_px.mean()
    px = _to_pixels(mesh_px, r)
    names = list(r.names)

    def around(name, radius=4):
        """The mesh pixels within ``radius`` of a joint's pixel."""
        c, rr = np.round(px[names.index(name)]).astype(int)
        box = (slice(rr - radius, rr + radius + 1), slice(c - radius, c + radius + 1))
        return img[box][mesh_px[box]]

    hand = around("lhand")
    assert len(hand) > 10
    # viridis, shaded: weight 1 is yellow (red and green over blue), weight 0 dark purple
    R, G, B = np.median(hand, axis=0)
    assert min(R, G) > 2 * B + 20, hand
    chest = around("back")
    R, G, B = np.median(chest, axis=0)
    assert B > G + 15 and R > G and max(R, G, B) < 130, chest
    assert px[names.index("lhand"), 0] < SIZE / 2  # the character's right (template l*) on the image's left


def test_screenshot_colours_bones_and_draws_the_skeleton(biped_rig, scope):
    r = biped_rig
    bare = _shot(scope, view.view_rig(r, skeleton=False))
    full = _shot(scope, view.view_rig(r))
    mesh_px = np.abs(bare - 255).sum(-1) > 30
    assert 0.04 < mesh_px.mean() < 0.6, mesh_px.mean()
    # coloured by dominant bone: many distinct hues on the mesh
    rgb = bare[mesh_px] / 255.0
    mx, mn = rgb.max(1), rgb.min(1)
    sat = (mx - mn) > 0.12
    hue = np.zeros(len(rgb))
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        sel = sat & (rgb.argmax(1) == k)
        hue[sel] = ((rgb[sel, i] - rgb[sel, j]) / (mx - mn)[sel] + 2 * k) / 6 % 1.0
    bins = np.bincount((hue[sat] * 36).astype(int) % 36, minlength=36)
    assert (bins >= 40).sum() >= 8, bins
    # the skeleton: the pixels that change lie on the bones, and every bone shows
    diff = np.abs(full - bare).sum(-1) > 60
    assert diff.sum() > 300
    px = _to_pixels(mesh_px, r)
    par = r.parents
    rows, cols = np.nonzero(diff)
    pts = np.stack([cols, rows, np.zeros(len(rows))], 1).astype(float)
    a = np.c_[px[par[1:]], np.zeros(len(par) - 1)]
    b = np.c_[px[1:], np.zeros(len(par) - 1)]
    dist = point_segment_distances(pts, a, b)
    near = dist.min(1) < 8.0
    assert near.mean() > 0.95, near.mean()
    per_bone = (dist < 4.0).sum(0)
    assert np.all(per_bone > 5), per_bone
