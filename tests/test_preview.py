"""Off-screen previews: GIF/PNG output with the right frames and visible content."""

import dataclasses

import numpy as np
from PIL import Image, ImageSequence
from scipy.spatial.transform import Rotation

from rigjax import deform, preview
from rigjax.motion import Motion
from rigjax.params import default_options


def _tube(n_rings=21, n_around=16, radius=0.15, length=2.0):
    y = np.linspace(0.0, length, n_rings)
    a = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([radius * np.cos(a), np.zeros_like(a), radius * np.sin(a)], 1)
    v = np.concatenate([ring + [0, yy, 0] for yy in y])
    f = []
    for i in range(n_rings - 1):
        for k in range(n_around):
            a0, a1 = i * n_around + k, i * n_around + (k + 1) % n_around
            f += [[a0, a1 + n_around, a1], [a0, a0 + n_around, a1 + n_around]]
    return v, np.array(f)


REST = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])
PARENTS = (-1, 0, 1)


def _bending(T=5):
    v, f = _tube()
    s = np.clip(v[:, 1] - 0.5, 0.0, 1.0)
    w = np.stack([1 - s, s], 1)
    rot = np.zeros((T, 3, 3))
    rot[:, 1, 2] = np.linspace(0.0, 1.5, T)  # bend joint 1 about z
    tr, pos = deform.pose_bones(rot, REST, PARENTS)
    return np.asarray(deform.lbs(v, w, tr)), f, np.asarray(pos), w


def test_gif_has_every_frame_and_visible_content(tmp_path):
    verts, f, pos, _ = _bending(T=5)
    frames = preview.render_frames(verts, f, pos, PARENTS, size=(160, 120))
    assert len(frames) == 5 and frames[0].shape == (120, 160, 3) and frames[0].dtype == np.uint8
    for fr in frames:
        ink = np.any(fr < 200, axis=-1).mean()
        assert 0.02 < ink < 0.9, ink  # something drawn, not everything
        red = (fr[..., 0] > 150) & (fr[..., 1] < 80) & (fr[..., 2] < 100)
        assert red.sum() > 10  # the bones
    assert all(np.abs(frames[i].astype(int) - frames[i + 1]).sum() > 0 for i in range(4))  # it moves
    p = preview.save_gif(tmp_path / "bend.gif", frames, fps=10)
    with Image.open(p) as im:
        assert im.n_frames == 5
        assert im.info["duration"] == 100
        assert all(fr.size == (160, 120) for fr in ImageSequence.Iterator(im))
    q = preview.save_png(tmp_path / "f.png", frames[2])
    np.testing.assert_array_equal(np.asarray(Image.open(q).convert("RGB")), frames[2])


def test_weights_image_shows_each_dominant_bone(tmp_path):
    v, f = _tube()
    w = np.zeros((len(v), 2))
    w[v[:, 1] < 1.0, 0] = 1.0
    w[v[:, 1] >= 1.0, 1] = 1.0
    img = preview.weights_image(v, f, w, REST, PARENTS, size=(200, 200)).astype(float)
    pal = preview.bone_colors(2)
    unit = img / np.maximum(np.linalg.norm(img, axis=-1, keepdims=True), 1e-9)
    for c in pal:
        match = unit @ (c / np.linalg.norm(c)) > 0.9995
        assert match.sum() > 200, c
    blend = preview.weights_image(v, f, np.full((len(v), 2), 0.5), mode="blend", size=(100, 100))
    assert blend.shape == (100, 100, 3)


def test_face_subsampling_and_a_static_mesh():
    v, f = _tube()
    frames = preview.render_frames(v, f, max_faces=50, size=(80, 80))
    assert len(frames) == 1 and np.any(frames[0] < 200)


def test_preview_params_set_the_defaults():
    """size, view and max_faces default to the PreviewParams given; keywords win over them."""
    v, f = _tube()
    base = default_options().preview
    small = dataclasses.replace(base, size=(64, 48))
    assert preview.render_frames(v, f, params=small)[0].shape == (48, 64, 3)
    assert preview.render_frames(v, f, size=(40, 40), params=small)[0].shape == (40, 40, 3)
    assert preview.render_frames(v, f)[0].shape == (base.size[1], base.size[0], 3)
    # Another camera gives another picture; fewer faces draw less.
    side = dataclasses.replace(small, view=(0.0, 0.0))
    a, b = preview.render_frames(v, f, params=small)[0], preview.render_frames(v, f, params=side)[0]
    assert np.abs(a.astype(int) - b).sum() > 0
    few = dataclasses.replace(small, max_faces=20)
    ink = [np.any(preview.render_frames(v, f, params=p)[0] < 200, axis=-1).sum() for p in (small, few)]
    assert ink[1] < ink[0]
    assert preview.weights_image(v, f, np.ones((len(v), 1)), params=small).shape == (48, 64, 3)


def test_render_motion_poses_every_step():
    v, f = _tube()
    s = np.clip(v[:, 1] - 0.5, 0.0, 1.0)
    w = np.stack([1 - s, s], 1)
    T = 6
    rot = np.tile(np.eye(3), (T, 3, 1, 1))
    rot[:, 1] = Rotation.from_rotvec(np.linspace(0, 1.2, T)[:, None] * [0.0, 0.0, 1.0]).as_matrix()
    mo = Motion(("a", "b", "c"), PARENTS, REST, rot, np.zeros((T, 3)), 30.0)
    frames, fps = preview.render_motion(v, f, w, mo, step=2, params=dataclasses.replace(
        default_options().preview, size=(64, 64)))
    assert len(frames) == 3 and fps == 15.0 and frames[0].shape == (64, 64, 3)
    assert np.abs(frames[0].astype(int) - frames[2]).sum() > 0


def test_rasterize_matches_brute_force():
    """Each pixel shows the nearest triangle covering its centre (checked against every face)."""
    rng = np.random.default_rng(3)
    W, H = 40, 30
    P = np.c_[rng.uniform(-5, W + 5, 60), rng.uniform(-5, H + 5, 60), rng.uniform(0, 1, 60)]
    F = rng.integers(0, 60, (25, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    cols = rng.uniform(size=(60, 3))
    _, face = preview.rasterize(P, F, (W, H), cols, np.ones(len(F)), chunk=500)
    yy, xx = np.mgrid[0:H, 0:W]
    c = np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5]
    best = np.full(W * H, -1)
    zbest = np.full(W * H, -np.inf)
    for k, (a, b, d) in enumerate(P[F]):
        M = np.array([[b[0] - a[0], d[0] - a[0]], [b[1] - a[1], d[1] - a[1]]])
        if abs(np.linalg.det(M)) < 1e-9:
            continue
        l1, l2 = np.linalg.solve(M, (c - a[:2]).T)
        inside = (l1 >= 1e-7) & (l2 >= 1e-7) & (l1 + l2 <= 1 - 1e-7)
        z = a[2] + l1 * (b[2] - a[2]) + l2 * (d[2] - a[2])
        win = inside & (z > zbest)
        best[win], zbest[win] = k, z[win]
    clear = best >= 0
    assert clear.sum() > 100
    assert (face[clear] == best[clear]).mean() > 0.99  # pixels on an edge may go either way
    assert ((face >= 0) == clear).mean() > 0.98


def _sphere(subdivisions):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_rig_preview_draws_a_solid_surface_fast(tmp_path):
    """A 82k-face sphere reads as a disc of the right area in both views (no see-through speckle)."""
    import time

    V, F = _sphere(6)  # 81,920 faces
    V = V + [0.0, 1.0, 0.0]
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])
    w = np.stack([1.0 - V[:, 1] / 2, V[:, 1] / 2], 1)
    params = dataclasses.replace(default_options().preview, size=(200, 200))
    t = time.perf_counter()
    img = preview.rig_preview(tmp_path / "p.png", V, F, joints, (-1, 0, 1), w, params=params)
    assert time.perf_counter() - t < 6.0  # about 1 s on one free core
    assert img.shape == (200, 402, 3) and Image.open(tmp_path / "p.png").size == (402, 200)
    # the scene spans y in [0, 2] (joints): 0.9 * 200 px for 2 units, so the unit sphere is 45 px across
    r_px = 0.9 * 200 / 2.0
    for panel in (img[:, :200], img[:, 202:]):
        ink = (panel.astype(int).sum(-1) < 3 * 250).sum()
        assert abs(ink - np.pi * r_px**2) / (np.pi * r_px**2) < 0.06, ink


def test_rig_preview_front_view_shows_the_left_on_the_right():
    """Template frame: the character faces +z, its left is +x: on the image's right in the front view."""
    V, F = _sphere(3)
    V = V * 0.3 + [1.0, 0.0, 0.0]  # a blob on the character's left
    W2, F2 = _sphere(3)
    V = np.concatenate([V, W2 * 0.3 + [0.0, 0.0, 0.0]])
    F = np.concatenate([F, F2 + len(W2)])
    joints = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    w = np.ones((len(V), 1))
    params = dataclasses.replace(default_options().preview, size=(100, 100))
    img = preview.rig_preview(None, V, F, joints, (-1, 0), w, params=params)
    front = img[20:, :100].astype(int).sum(-1) < 3 * 250
    cols = np.flatnonzero(front.any(0))
    assert cols.max() > 80 and cols.min() < 30  # centre blob left of the image middle, +x blob right
    rot = preview.rig_preview(None, V @ np.diag([-1.0, 1.0, -1.0]).T, F, joints * [-1, 1, -1], (-1, 0), w,
                              rotation=np.diag([-1.0, 1.0, -1.0]), params=params)
    np.testing.assert_array_equal(rot, img)  # ``rotation`` brings a turned mesh back to the template frame
