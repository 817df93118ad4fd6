"""Skinned glTF export: the Khronos validator, and the file's own skinning re-evaluated from its accessors."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
from conftest import require_shared
from scipy.spatial.transform import Rotation

from rigjax import deform, motion
from rigjax.io.gltf import GltfError, limit_influences, write_rig_glb
from rigjax.motion import Motion
from rigjax.params import GltfParams
from rigjax.skeleton import load_skeleton

HERE = Path(__file__).resolve().parent
# a chain up the y axis (0..5) and a side branch (6) off joint 2
REST = np.array([[0, 0, 0], [0, 0.4, 0], [0, 0.8, 0], [0, 1.2, 0], [0, 1.6, 0], [0, 2.0, 0], [0.3, 0.8, 0.0]])
PARENTS = (-1, 0, 1, 2, 3, 4, 2)
NAMES = ("root", "a", "b", "c", "d", "tip", "side")


def _tube(n_rings=21, n_around=12, radius=0.15, length=2.0):
    y = np.linspace(0.0, length, n_rings)
    a = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([radius * np.cos(a), np.zeros_like(a), radius * np.sin(a)], 1)
    v = np.concatenate([ring + [0, yy, 0] for yy in y] + [[[0, 0, 0]], [[0, length, 0]]])
    f = []
    for i in range(n_rings - 1):
        for k in range(n_around):
            a0, a1 = i * n_around + k, i * n_around + (k + 1) % n_around
            f += [[a0, a1 + n_around, a1], [a0, a0 + n_around, a1 + n_around]]
    c0, c1, last = len(v) - 2, len(v) - 1, (n_rings - 1) * n_around
    for k in range(n_around):
        f += [[c0, k, (k + 1) % n_around], [c1, last + (k + 1) % n_around, last + k]]
    return v, np.array(f)


def _bone_weights(v, sparse: bool):
    """Gaussian falloff from each bone's midpoint: 6 bones, all positive, or only the 3 nearest."""
    mids = np.array([(REST[j] + REST[PARENTS[j]]) / 2 for j in range(1, 7)])
    d2 = ((v[:, None] - mids[None]) ** 2).sum(-1)
    w = np.exp(-d2 / 0.1)
    if sparse:
        far = np.argsort(d2, axis=1)[:, 3:]
        np.put_along_axis(w, far, 0.0, axis=1)
    return w / w.sum(1, keepdims=True)


def _motion(T=6, seed=0):
    rng = np.random.default_rng(seed)
    rot = Rotation.from_rotvec(rng.normal(scale=0.4, size=(T * 7, 3))).as_matrix().reshape(T, 7, 3, 3)
    return Motion(NAMES, PARENTS, REST, rot, rng.normal(scale=0.2, size=(T, 3)), 30.0, "test")


# --------------------------------------------------------------------------- reading the file back


def _load(path):
    g = gl.GLTF2().load_binary(str(path))
    return g, g.binary_blob()


_DT = {
    gl.FLOAT: np.float32,
    gl.UNSIGNED_BYTE: np.uint8,
    gl.UNSIGNED_SHORT: np.uint16,
    gl.UNSIGNED_INT: np.uint32,
}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _acc(g, blob, i):
    a = g.accessors[i]
    bv = g.bufferViews[a.bufferView]
    dt = np.dtype(_DT[a.componentType])
    n = _NC[a.type]
    start = (bv.byteOffset or 0) + (a.byteOffset or 0)
    arr = np.frombuffer(blob, dtype=dt, count=a.count * n, offset=start)
    return arr.reshape(a.count, n) if n > 1 else arr


def _trs(node, rotation=None, translation=None):
    m = np.eye(4)
    t = translation if translation is not None else (node.translation or [0, 0, 0])
    q = rotation if rotation is not None else (node.rotation or [0, 0, 0, 1])
    m[:3, :3] = Rotation.from_quat(q).as_matrix()
    m[:3, 3] = t
    assert node.matrix is None and node.scale is None
    return m


def _skin_from_file(path, frame=None):
    """Posed vertices evaluated from the file alone (glTF skinning), and the file's pieces."""
    g, blob = _load(path)
    prim = g.meshes[0].primitives[0]
    v = _acc(g, blob, prim.attributes.POSITION).astype(np.float64)
    idx = _acc(g, blob, prim.attributes.JOINTS_0).astype(np.int64)
    w = _acc(g, blob, prim.attributes.WEIGHTS_0).astype(np.float64)
    skin = g.skins[0]
    ibm = _acc(g, blob, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    rot, tra = {}, {}
    if frame is not None:
        anim = g.animations[0]
        for ch in anim.channels:
            out = _acc(g, blob, anim.samplers[ch.sampler].output)[frame]
            (rot if ch.target.path == "rotation" else tra)[ch.target.node] = out
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}
    glob = {}

    def world(i):
        if i not in glob:
            local = _trs(g.nodes[i], rot.get(i), tra.get(i))
            glob[i] = local if i not in parent else world(parent[i]) @ local
        return glob[i]

    jm = np.stack([world(n) @ ibm[k] for k, n in enumerate(skin.joints)])  # joint matrices
    mesh_node = next(i for i, n in enumerate(g.nodes) if n.mesh is not None)
    posed = np.einsum("vk,vkij,vj->vi", w, jm[idx][..., :3, :], np.c_[v, np.ones(len(v))])
    return posed, dict(g=g, blob=blob, v=v, idx=idx, w=w, ibm=ibm, world=world, mesh_node=mesh_node, jm=jm)


def test_file_structure_accessors_and_bind_pose(tmp_path):
    v, f = _tube()
    bw = _bone_weights(v, sparse=False)
    p = write_rig_glb(tmp_path / "rig.glb", v, f, REST, PARENTS, NAMES, bw)
    posed, d = _skin_from_file(p)
    g = d["g"]
    prim = g.meshes[0].primitives[0]
    assert g.accessors[prim.attributes.POSITION].count == len(v)
    assert g.accessors[prim.indices].count == 3 * len(f)
    np.testing.assert_array_equal(_acc(g, d["blob"], prim.indices).reshape(-1, 3), f)
    nrm = _acc(g, d["blob"], prim.attributes.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-6)
    # the mesh node is untransformed and not inside the joint hierarchy; the skeleton root is a joint
    mesh = g.nodes[d["mesh_node"]]
    assert mesh.translation is None and mesh.rotation is None and mesh.matrix is None and mesh.skin == 0
    skin = g.skins[0]
    assert skin.skeleton in skin.joints and [g.nodes[n].name for n in skin.joints] == list(NAMES)
    # weights: sum to 1, at most four, equal to the brute-force top-4 of the joint weights
    w, idx = d["w"], d["idx"]
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    assert w.shape[1] == 4 and np.all(w >= 0)
    jw = np.zeros((len(v), 7))
    for b in range(6):
        jw[:, PARENTS[b + 1]] += bw[:, b]  # bone b moves with joint parents[b+1]
    for i in range(0, len(v), 7):
        best = np.argsort(-jw[i])[:4]
        expect = dict(zip(best, jw[i, best] / jw[i, best].sum()))
        got = {}
        for j, x in zip(idx[i], w[i]):
            if x > 0:
                got[j] = got.get(j, 0.0) + x
        assert set(got) == {j for j, x in expect.items() if x > 0}
        for j in got:
            assert got[j] == pytest.approx(expect[j], abs=1e-6)
    # bind pose: IBM x joint world matrix is the identity, so the rest mesh comes back
    for k, n in enumerate(skin.joints):
        np.testing.assert_allclose(d["ibm"][k] @ d["world"](n), np.eye(4), atol=1e-6)
    np.testing.assert_allclose(posed, v, atol=1e-5)


def test_animation_reproduces_deform_lbs(tmp_path):
    v, f = _tube()
    bw = _bone_weights(v, sparse=True)  # <= 3 bones per vertex, so no truncation
    m = _motion()
    p = write_rig_glb(tmp_path / "anim.glb", v, f, REST, PARENTS, NAMES, bw, animation=m)
    g, blob = _load(p)
    anim = g.animations[0]
    times = _acc(g, blob, anim.samplers[0].input)
    np.testing.assert_allclose(times, m.times, atol=1e-6)
    assert {s.interpolation for s in anim.samplers} == {"LINEAR"}
    tr, _ = deform.pose_bones(m.rotations, REST, PARENTS, m.root_translation)
    expect = np.asarray(deform.lbs(v, bw, tr))
    for t in range(m.n_frames):
        posed, _ = _skin_from_file(p, frame=t)
        np.testing.assert_allclose(posed, expect[t], atol=2e-5)


def test_tuple_animation_and_quaternion_signs(tmp_path):
    v, f = _tube()
    m = _motion(T=4, seed=1)
    q = m.quaternions()
    q[1::2] *= -1  # the writer must make consecutive keys sign-continuous
    p = write_rig_glb(
        tmp_path / "t.glb",
        v,
        f,
        REST,
        PARENTS,
        NAMES,
        _bone_weights(v, True),
        (m.times, q, m.root_translation),
    )
    g, blob = _load(p)
    for s in g.animations[0].samplers[:7]:
        out = _acc(g, blob, s.output).astype(np.float64)
        assert np.all(np.sum(out[1:] * out[:-1], axis=1) > 0)
    np.testing.assert_allclose(
        _acc(g, blob, g.animations[0].samplers[7].output), REST[0] + m.root_translation, atol=1e-6
    )


def test_limit_influences_brute_force():
    rng = np.random.default_rng(3)
    w = rng.random((50, 9)) * (rng.random((50, 9)) < 0.6)
    w[0] = 0.0  # a vertex without weights goes to its fallback joint
    idx, top = limit_influences(w, 4, fallback=np.full(50, 5))
    assert top.dtype == np.float32
    assert np.all(np.abs(top.sum(1, dtype=np.float32) - 1) <= 2 * np.finfo(np.float32).eps)
    assert idx[0, 0] == 5 and top[0, 0] == 1.0
    for i in range(1, 50):
        keep = np.argsort(-w[i], kind="stable")[:4]
        keep = keep[w[i, keep] > 0]
        np.testing.assert_allclose(top[i, : len(keep)], w[i, keep] / w[i, keep].sum(), atol=1e-6)
        np.testing.assert_array_equal(idx[i, : len(keep)], keep)
        assert np.all(top[i, len(keep) :] == 0) and np.all(idx[i, len(keep) :] == 0)


def test_gltf_params_set_the_influences(tmp_path):
    """``params.max_influences`` caps the joints per vertex; the keyword wins over it."""
    v, f = _tube()
    bw = _bone_weights(v, False)  # every bone weighted: 4 joints per vertex by default

    def used(path):
        g, blob = _load(path)
        return (_acc(g, blob, g.meshes[0].primitives[0].attributes.WEIGHTS_0) > 0).sum(1)

    assert used(write_rig_glb(tmp_path / "d.glb", v, f, REST, PARENTS, NAMES, bw)).max() == 4
    k2 = GltfParams(max_influences=2)
    two = write_rig_glb(tmp_path / "p.glb", v, f, REST, PARENTS, NAMES, bw, params=k2)
    assert used(two).max() == 2 and used(two).min() >= 1
    one = write_rig_glb(tmp_path / "k.glb", v, f, REST, PARENTS, NAMES, bw, max_influences=1, params=k2)
    assert used(one).max() == 1
    with pytest.raises(GltfError, match="max_influences"):
        write_rig_glb(tmp_path / "x.glb", v, f, REST, PARENTS, NAMES, bw, params=GltfParams(max_influences=5))


def test_inconsistent_inputs_raise(tmp_path):
    v, f = _tube()
    bw = _bone_weights(v, True)
    with pytest.raises(GltfError, match="weights must be"):
        write_rig_glb(tmp_path / "x.glb", v, f, REST, PARENTS, NAMES, bw[:, :4])
    with pytest.raises(GltfError, match="face indices"):
        write_rig_glb(tmp_path / "x.glb", v, f + len(v), REST, PARENTS, NAMES, bw)
    with pytest.raises(GltfError, match="parents"):
        write_rig_glb(tmp_path / "x.glb", v, f, REST, (-1, 0, 1, 2, 3, 4, 6), NAMES, bw)
    m = _motion(T=3)
    with pytest.raises(GltfError, match="strictly increasing"):
        write_rig_glb(
            tmp_path / "x.glb",
            v,
            f,
            REST,
            PARENTS,
            NAMES,
            bw,
            (np.zeros(3), m.quaternions(), m.root_translation),
        )


# --------------------------------------------------------------------------- the Khronos validator


@pytest.fixture(scope="module")
def validator():
    """(node, module dir) with ``gltf-validator`` installed under ~/.cache (once), or skip."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("the Khronos glTF validator needs node and npm, which are not installed")
    cache = Path(
        os.environ.get("RIGJAX_GLTF_VALIDATOR_DIR", Path.home() / ".cache" / "rigjax-gltf-validator")
    )
    if not (cache / "node_modules" / "gltf-validator").is_dir():
        cache.mkdir(parents=True, exist_ok=True)
        try:
            r = subprocess.run(
                [npm, "install", "--no-audit", "--no-fund", "--prefix", str(cache), "gltf-validator"],
                capture_output=True, text=True, timeout=300,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            pytest.skip("npm install gltf-validator timed out (offline?)")
        if r.returncode != 0:
            pytest.skip(f"npm install gltf-validator failed (offline?): {r.stderr.strip()[-300:]}")
    return node, cache


def _validate(validator, path):
    node, cache = validator
    r = subprocess.run(
        [node, str(HERE / "gltf_validate.mjs"), str(cache), str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _errors(report):
    return [m for m in report["issues"]["messages"] if m["severity"] == 0]


def test_khronos_validator_reports_no_errors(tmp_path, validator):
    v, f = _tube()
    bw = _bone_weights(v, sparse=False)
    for name, anim in (("static.glb", None), ("animated.glb", _motion())):
        p = write_rig_glb(tmp_path / name, v, f, REST, PARENTS, NAMES, bw, animation=anim)
        report = _validate(validator, p)
        assert report["issues"]["numErrors"] == 0, _errors(report)
        assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]
        info = report["info"]
        assert info["animationCount"] == (0 if anim is None else 1) and info["hasSkins"] is True


def test_khronos_validator_catches_a_broken_file(tmp_path, validator):
    v, f = _tube()
    p = write_rig_glb(tmp_path / "ok.glb", v, f, REST, PARENTS, NAMES, _bone_weights(v, True))
    g, _ = _load(p)
    g.accessors[g.meshes[0].primitives[0].attributes.POSITION].max = [9.0, 9.0, 9.0]
    g.save_binary(str(tmp_path / "broken.glb"))
    report = _validate(validator, tmp_path / "broken.glb")
    assert report["issues"]["numErrors"] > 0
    assert any(m["code"] == "ACCESSOR_MAX_MISMATCH" for m in _errors(report))


def test_retargeted_demo_walk_exports_a_valid_animated_rig(tmp_path, validator):
    m = motion.load_motion(require_shared("corpus", "motion", "walk.txt")).slice(0, 600)
    human = load_skeleton("human")
    rest = human.scaled_positions
    # a capsule-ish stick figure: rings of vertices around each bone, rigidly weighted to it
    v, f, w = [], [], []
    for b in range(len(rest) - 1):
        a, c = rest[human.parents[b + 1]], rest[b + 1]
        tv, tf = _tube(n_rings=4, n_around=6, radius=0.02, length=1.0)
        d = c - a
        R = motion.rotation_between([0, 1, 0], d if np.linalg.norm(d) > 0 else [0, 1, 0])
        tv = (tv * [1, max(np.linalg.norm(d), 1e-3), 1]) @ R.T + a
        f.append(tf + sum(len(x) for x in v))
        v.append(tv)
        w.append(np.eye(len(rest) - 1)[np.full(len(tv), b)])
    v, f, w = np.concatenate(v), np.concatenate(f), np.concatenate(w)
    p = write_rig_glb(tmp_path / "walk.glb", v, f, rest, human.parents, human.names, w, animation=m)
    report = _validate(validator, p)
    assert report["issues"]["numErrors"] == 0, _errors(report)
    g, blob = _load(p)
    times = _acc(g, blob, g.animations[0].samplers[0].input)
    assert len(times) == 600 and times[-1] == pytest.approx(599 / 120, rel=1e-6)


# --------------------------------------------------------------------------- sides and the look


def test_side_names_put_dot_L_at_plus_x():
    """The character faces +z with y up, so its left is +x: Blender's ``.L`` goes there."""
    from rigjax.io.gltf import side_names

    for t in ("human", "quadruped", "horse", "centaur"):
        s = load_skeleton(t)
        out = side_names(s.names, s.positions)
        assert len(set(out)) == len(out)
        for n, p, orig in zip(out, s.positions, s.names, strict=True):
            if n.endswith(".L"):
                assert p[0] > 0, (t, orig, n)
            elif n.endswith(".R"):
                assert p[0] < 0, (t, orig, n)
            else:
                assert abs(p[0]) < 1e-9 and n == orig
        # each .L has its .R mirror image
        pos = {n: p for n, p in zip(out, s.positions, strict=True)}
        for n in out:
            if n.endswith(".L"):
                np.testing.assert_allclose(pos[n[:-2] + ".R"], pos[n] * [-1, 1, 1])
    human = dict(zip(load_skeleton("human").names, side_names(*_np(load_skeleton("human"))), strict=True))
    assert human["lhand"] == "hand.R" and human["rhand"] == "hand.L" and human["hips"] == "hips"


def _np(s):
    return s.names, s.positions


def _textured_tube(tmp_path, seam=True):
    """A tube OBJ with a UV seam (the first column's vertices carry u = 0 and u = 1), an MTL and a PNG."""
    from PIL import Image

    v, f = _tube(n_rings=9, n_around=8)
    n_around, n_rings = 8, 9
    # vt: a grid of (n_around + 1) columns per ring; the caps use vt 0
    vt = [[k / n_around, i / (n_rings - 1)] for i in range(n_rings) for k in range(n_around + 1)]
    corner_vt = np.zeros_like(f)
    for t, tri in enumerate(f):
        for c, vi in enumerate(tri):
            if vi >= n_rings * n_around:
                corner_vt[t, c] = 0
                continue
            i, k = divmod(int(vi), n_around)
            ks = [divmod(int(x), n_around)[1] for x in tri if x < n_rings * n_around]
            if seam and k == 0 and max(ks) == n_around - 1:
                k = n_around  # the far side of the seam
            corner_vt[t, c] = i * (n_around + 1) + k
    png = tmp_path / "skin.png"
    Image.fromarray(np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3) * 5).save(png)
    (tmp_path / "tube.mtl").write_text("newmtl skin\nKd 0.8 0.8 0.8\nmap_Kd skin.png\n")
    lines = ["mtllib tube.mtl"] + [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in v]
    lines += [f"vt {a:.17g} {b:.17g}" for a, b in vt] + ["usemtl skin"]
    for tri, tv in zip(f, corner_vt, strict=True):
        lines.append("f " + " ".join(f"{a + 1}/{b + 1}" for a, b in zip(tri, tv, strict=True)))
    (tmp_path / "tube.obj").write_text("\n".join(lines) + "\n")
    return tmp_path / "tube.obj", v, f, np.array(vt), corner_vt, png.read_bytes()


def _write_from_mesh(path, m, bw, names=NAMES):
    """What Rig.to_gltf does for a mesh with an appearance, on the test chain."""
    from rigjax.io.gltf import vertex_normals

    a = m.appearance
    V_in = m.input_arrays[0]
    w = m.to_input_order(bw, fill="nearest")[a.vertex]
    normals = m.to_input_order(vertex_normals(m.input_vertices, m.faces), fill="nearest")[a.vertex]
    return write_rig_glb(
        path, V_in[a.vertex], a.faces, REST, PARENTS, names, w, normals=normals, uv=a.uv,
        face_material=a.material, materials=a,
    )


def test_obj_mtl_texture_survives_into_the_glb(tmp_path):
    from rigjax.mesh import load_mesh

    obj, v, f, vt, corner_vt, png = _textured_tube(tmp_path)
    m = load_mesh(obj)
    assert m.n_vertices == len(v)  # the geometry is welded as before: the seam is no crease
    a = m.appearance
    assert a is not None and len(a.images) == 1 and a.images[0] == (png, "image/png")
    n_pairs = len({(int(x), int(y)) for x, y in zip(f.ravel(), corner_vt.ravel(), strict=True)})
    assert len(a.vertex) == n_pairs > len(v)  # split along the seam
    p = _write_from_mesh(tmp_path / "tube.glb", m, _bone_weights(m.input_vertices, sparse=False))
    g, blob = _load(p)
    prim = g.meshes[0].primitives[0]
    pos = _acc(g, blob, prim.attributes.POSITION)
    uv = _acc(g, blob, prim.attributes.TEXCOORD_0)
    faces = _acc(g, blob, prim.indices).reshape(-1, 3)
    # every corner: the OBJ's position and its vt, flipped to glTF's top-left origin
    np.testing.assert_allclose(pos[faces], v[f], atol=1e-6)
    want = vt[corner_vt] * [1, -1] + [0, 1]
    np.testing.assert_allclose(uv[faces], want, atol=1e-6)
    # copies of a vertex on the seam move together: the same joints and weights
    j, w = _acc(g, blob, prim.attributes.JOINTS_0), _acc(g, blob, prim.attributes.WEIGHTS_0)
    key = {}
    for k in range(len(pos)):
        key.setdefault(tuple(pos[k]), []).append(k)
    seams = [ks for ks in key.values() if len(ks) > 1]
    assert seams
    for ks in seams:
        assert (j[ks] == j[ks[0]]).all() and (w[ks] == w[ks[0]]).all()
    mat = g.materials[prim.material]
    tex = g.textures[mat.pbrMetallicRoughness.baseColorTexture.index]
    img = g.images[tex.source]
    bv = g.bufferViews[img.bufferView]
    assert img.mimeType == "image/png" and blob[bv.byteOffset : bv.byteOffset + bv.byteLength] == png
    assert mat.pbrMetallicRoughness.metallicFactor == 0.0


def test_textured_glbs_pass_the_khronos_validator(tmp_path, validator):
    from rigjax.mesh import load_mesh

    obj = _textured_tube(tmp_path)[0]
    m = load_mesh(obj)
    bw = _bone_weights(m.input_vertices, sparse=False)
    p = _write_from_mesh(tmp_path / "tex.glb", m, bw)
    report = _validate(validator, p)
    assert report["issues"]["numErrors"] == 0, _errors(report)
    assert report["info"]["materialCount"] == 1 and report["info"]["hasTextures"] is True


def test_cesium_man_keeps_its_material_and_image(tmp_path, validator):
    """CesiumMan (a dev model): the same material, sampler and JPEG bytes; its TEXCOORD_0 per corner."""
    from rigjax.mesh import load_mesh

    path = require_shared("corpus", "rigged", "cesium_man", "CesiumMan.glb")
    src, src_blob = _load(path)
    m = load_mesh(path)
    bw = _bone_weights(m.input_vertices * 1.3, sparse=False)
    out = _write_from_mesh(tmp_path / "cesium.glb", m, bw)
    g, blob = _load(out)
    report = _validate(validator, out)
    assert report["issues"]["numErrors"] == 0, _errors(report)

    def image_bytes(gg, bb, i):
        bv = gg.bufferViews[gg.images[i].bufferView]
        return bytes(bb[(bv.byteOffset or 0) : (bv.byteOffset or 0) + bv.byteLength])

    assert len(g.images) == len(src.images) == 1
    assert image_bytes(g, blob, 0) == image_bytes(src, src_blob, 0) and g.images[0].mimeType == "image/jpeg"
    a, b = g.materials[0], src.materials[0]
    assert a.name == b.name
    assert a.pbrMetallicRoughness.baseColorFactor == b.pbrMetallicRoughness.baseColorFactor
    for key in ("wrapS", "wrapT", "minFilter", "magFilter"):
        assert getattr(g.samplers[0], key) == getattr(src.samplers[0], key)
    # each output corner has the input corner's texture coordinates, faces in the input's order
    sp = src.meshes[0].primitives[0]
    in_uv = _acc(src, src_blob, sp.attributes.TEXCOORD_0)
    in_f = _acc(src, src_blob, sp.indices).reshape(-1, 3).astype(np.int64)
    prim = g.meshes[0].primitives[0]
    out_uv = _acc(g, blob, prim.attributes.TEXCOORD_0)
    out_f = _acc(g, blob, prim.indices).reshape(-1, 3)
    assert len(out_f) == len(in_f)
    np.testing.assert_allclose(out_uv[out_f], in_uv[in_f], atol=1e-6)
