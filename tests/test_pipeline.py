"""End to end: the Python API (rig, Rig, save/load), the CLI and its error handling."""

import json
import os
import shutil

import numpy as np
import pytest
from test_gltf import _validate, validator  # noqa: F401  (the validator fixture)

from rigjax import RigError
from rigjax.cli import main
from rigjax.pipeline import Rig, load_rig, rig, save_animation
from rigjax.procedural import make_biped


@pytest.fixture(scope="module")
def biped():
    return make_biped()


@pytest.fixture(scope="module")
def given_rig(biped) -> Rig:
    return rig(biped.to_mesh(), "human", joints=biped.joints)


def test_given_joints_skin_only(given_rig, biped):
    r = given_rig
    assert r.weights.shape == (r.mesh.n_vertices, 17)
    assert np.isfinite(r.weights).all() and (r.weights >= 0).all()
    np.testing.assert_allclose(r.weights.sum(1), 1.0, atol=1e-9)
    np.testing.assert_allclose(r.joints, biped.joints, atol=1e-9)
    # The hand vertices belong to the forearm bone (bone b = joint b+1 -> parent; lhand is 14).
    hand = np.argsort(np.linalg.norm(r.vertices - biped.joint("lhand"), axis=1))[:20]
    assert (r.weights[hand].argmax(1) == 13).mean() > 0.9
    assert set(r.report["timings"]) >= {"attach", "total"}


def test_identity_pose_is_rest(given_rig):
    r = given_rig
    rest = r.deform(np.zeros((r.skeleton.n_joints, 3)))
    np.testing.assert_allclose(rest, r.vertices, atol=1e-9)
    bent = np.zeros((r.skeleton.n_joints, 3))
    bent[r.skeleton.index("lelbow")] = [0.0, 0.0, 1.0]
    moved = np.linalg.norm(r.deform(bent) - r.vertices, axis=1)
    assert moved.max() > 0.01 and np.median(moved) < 1e-6  # only the forearm moves


def test_save_and_load_roundtrip(given_rig, tmp_path):
    out = given_rig.save(tmp_path / "rig")
    names = {p.name for p in out.iterdir()}
    assert {"skeleton.out", "attachment.out", "rig.glb", "report.json", "mesh.obj"} <= names
    assert not [n for n in names if n.startswith(".rigjax-")]
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask  # the usual folder mode, not mkdtemp's 0700
    rep = json.loads((out / "report.json").read_text())
    assert rep["skeleton"] == "human" and "total" in rep["timings"]
    back = load_rig(out)
    np.testing.assert_allclose(back.joints, given_rig.joints, atol=1e-5 * np.abs(given_rig.joints).max())
    np.testing.assert_allclose(back.weights, given_rig.weights, atol=1e-3)  # 1e-4 rounding, renormalised
    gif = save_animation(back, _wave(back), tmp_path / "wave.gif", step=4)
    glb = save_animation(back, _wave(back), tmp_path / "wave.glb")
    assert gif.stat().st_size > 1000 and glb.stat().st_size > 1000


def _wave(r):
    from rigjax.demo import procedural_walk

    return procedural_walk(r, n_frames=8)


def test_save_failure_leaves_nothing(given_rig, tmp_path, monkeypatch):
    import rigjax.io.gltf as gltf

    def boom(*a, **k):
        raise RigError("disk full")

    monkeypatch.setattr(gltf, "write_rig_glb", boom)
    with pytest.raises(RigError):
        given_rig.save(tmp_path / "rig")
    assert not (tmp_path / "rig").exists()
    assert not list(tmp_path.glob(".rigjax-tmp-*"))


def test_bad_given_joints(biped):
    with pytest.raises(RigError, match="18 finite 3D points"):
        rig(biped.to_mesh(), "human", joints=biped.joints[:5])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["rig", "/nonexistent/mesh.obj"], "no such file"),
        (["rig", "{mesh}", "--skeleton", "octopus"], "unknown skeleton"),
        (["rig", "{mesh}", "--config", "/nonexistent.toml"], "no such configuration file"),
        (["rig", "{mesh}", "--joints", "{bad_joints}"], "skeleton.out"),
        (["animate", "/nonexistent_dir", "walk.txt", "--out", "x.glb"], "not a rig folder"),
        (["rig", "{mesh}", "--hint", "lhand=1,2"], "expected NAME=X,Y,Z"),
        (["rig", "{mesh}", "--hint", "octopus=0,0,0"], "octopus"),
    ],
)
def test_cli_errors_are_one_line(argv, message, tmp_path, capsys, biped):
    mesh = tmp_path / "m.obj"
    biped.to_mesh().to_trimesh().export(mesh)
    bad = tmp_path / "skeleton.out"
    bad.write_text("0 1 2\n")
    argv = [a.format(mesh=mesh, bad_joints=bad) for a in argv]
    rc = main(argv + (["--out", str(tmp_path / "o")] if argv[0] == "rig" else []))
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("[rigjax]")]
    assert rc != 0
    assert len(err) == 1 and message in err[0], err
    assert "Traceback" not in err[0]
    assert not (tmp_path / "o" / "rig.glb").exists()


def test_full_pipeline_on_procedural_biped(biped, tmp_path):
    """Embedding + refinement + skinning find the procedural character's own joints."""
    r = rig(biped.to_mesh(), "human")
    height = np.ptp(biped.vertices, axis=0).max()
    err = np.linalg.norm(r.joints - biped.joints, axis=1) / height
    left = [r.skeleton.index(n) for n in ("lhand", "lfoot", "lknee", "lelbow")]
    right = [r.skeleton.index(n) for n in ("rhand", "rfoot", "rknee", "relbow")]
    assert (r.joints[left, 0] < r.joints[right, 0]).all(), "left and right swapped"
    assert np.median(err) < 0.05, err
    assert err.max() < 0.15, err
    rep = r.report
    assert {"discretize", "discrete", "refine", "attach", "total"} <= set(rep["timings"])
    assert rep["discrete"]["penalty"] < 1.0


def test_thin_shape_fails_with_a_clear_error(tmp_path):
    import trimesh

    from rigjax import EmbeddingError
    from rigjax.procedural import make_box

    V, F = make_box(extents=(1.0, 1.0, 0.001))
    path = tmp_path / "plate.obj"
    trimesh.Trimesh(V, F, process=False).export(path)
    with pytest.raises(EmbeddingError, match="plate.obj: no interior spheres"):
        rig(path)


def test_rig_glb_passes_the_khronos_validator(given_rig, tmp_path, validator):  # noqa: F811
    out = given_rig.save(tmp_path / "rig")
    anim = save_animation(given_rig, _wave(given_rig), tmp_path / "walk.glb")
    for path in (out / "rig.glb", anim):
        report = _validate(validator, path)
        assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
        assert report["info"]["hasSkins"] is True


def test_rotated_input_rigs_like_the_upright_one(biped):
    """A character facing +x rigged with rotate=("y", -90) matches the upright rig, rotated."""
    from rigjax.mesh import mesh_from_arrays
    from rigjax.pipeline import rotation_matrix

    R = rotation_matrix(("y", 90.0))  # upright (faces +z) -> faces +x
    sideways = mesh_from_arrays(biped.vertices @ R.T, biped.faces, source="<sideways>")
    r = rig(sideways, "human", rotate=("y", -90.0))
    truth = biped.joints @ R.T
    height = np.ptp(biped.vertices, axis=0).max()
    err = np.linalg.norm(r.joints - truth, axis=1) / height
    assert np.median(err) < 0.05 and err.max() < 0.15, err
    np.testing.assert_allclose(rotation_matrix(("y", -90.0)) @ R, np.eye(3), atol=1e-12)
    with pytest.raises(RigError, match="rotation axis"):
        rotation_matrix(("w", 10.0))


# --------------------------------------------------------------------------- a folder that stands alone


def _textured_biped_obj(folder, biped):
    """The biped as an OBJ + MTL + PNG whose back faces use copies of the vertices (welded on
    intake) and a second set of texture coordinates: a UV seam all around the body."""
    from PIL import Image

    V, F = biped.vertices, biped.faces
    back = V[F].mean(1)[:, 2] < 0
    lo, hi = V.min(0), V.max(0)
    uv = (V[:, :2] - lo[:2]) / (hi - lo)[:2] * [0.5, 1.0]
    Fv = np.where(back[:, None], F + len(V), F)  # the back uses the copies
    Ft = Fv.copy()
    png = folder / "skin.png"
    Image.fromarray((np.random.default_rng(0).random((8, 8, 3)) * 255).astype(np.uint8)).save(png)
    (folder / "body.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n")
    lines = ["mtllib body.mtl"] + [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.concatenate([V, V])]
    lines += [f"vt {a:.17g} {b:.17g}" for a, b in np.concatenate([uv, uv + [0.5, 0.0]])] + ["usemtl skin"]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in Fv + 1]
    (folder / "body.obj").write_text("\n".join(lines) + "\n")
    vt = np.concatenate([uv, uv + [0.5, 0.0]])
    return folder / "body.obj", np.concatenate([V, V])[Fv], vt[Ft], png.read_bytes()


def _glb_corners(path):
    import pygltflib as gl

    g = gl.GLTF2().load_binary(str(path))
    blob = g.binary_blob()

    def acc(i, n):
        a = g.accessors[i]
        bv = g.bufferViews[a.bufferView]
        dt = {gl.FLOAT: np.float32, gl.UNSIGNED_SHORT: np.uint16, gl.UNSIGNED_INT: np.uint32}[a.componentType]
        start = (bv.byteOffset or 0) + (a.byteOffset or 0)
        return np.frombuffer(blob, dt, a.count * n, start).reshape(a.count, n)

    prim = g.meshes[0].primitives[0]
    faces = acc(prim.indices, 1).reshape(-1, 3)
    img = g.images[g.textures[g.materials[prim.material].pbrMetallicRoughness.baseColorTexture.index].source]
    bv = g.bufferViews[img.bufferView]
    return g, acc(prim.attributes.POSITION, 3)[faces], acc(prim.attributes.TEXCOORD_0, 2)[faces], bytes(
        blob[bv.byteOffset : bv.byteOffset + bv.byteLength]
    )


def test_rig_folder_stands_alone_and_keeps_the_look(biped, tmp_path):
    """Rig a textured OBJ, delete it (and its MTL and PNG): load_rig and `rigjax animate` still work,
    with the same weights, texture coordinates and image."""
    from rigjax.demo import procedural_walk
    from rigjax.motion import write_bvh

    src = tmp_path / "src"
    src.mkdir()
    obj, corner_pos, corner_uv, png = _textured_biped_obj(src, biped)
    r = rig(obj, "human", joints=biped.joints)
    assert r.mesh.n_vertices == len(biped.vertices)  # the copies were welded
    out = r.save(tmp_path / "rig")
    assert {"mesh.obj", "preview.png", "rig.glb", "attachment.out"} <= {p.name for p in out.iterdir()}
    _, pos, uv, image = _glb_corners(out / "rig.glb")
    np.testing.assert_allclose(pos, corner_pos, atol=1e-5)
    np.testing.assert_allclose(uv, corner_uv * [1, -1] + [0, 1], atol=1e-6)  # glTF's origin: top left
    assert image == png
    rows = pinocchio_rows(out / "attachment.out")
    assert rows == 2 * len(biped.vertices)  # one row per input vertex, as Pinocchio writes them
    shutil.rmtree(src)
    back = load_rig(out)
    np.testing.assert_allclose(back.weights, r.weights, atol=1e-3)
    np.testing.assert_allclose(back.input_weights, r.input_weights, atol=1e-3)
    np.testing.assert_allclose(back.joints, r.joints, atol=1e-5)
    walk = write_bvh(tmp_path / "walk.bvh", procedural_walk(back, n_frames=6))
    assert main(["animate", str(out), str(walk), "--out", str(tmp_path / "walk.glb")]) == 0
    g, pos2, uv2, image2 = _glb_corners(tmp_path / "walk.glb")
    assert g.animations and image2 == png
    np.testing.assert_allclose(uv2, uv, atol=0)
    np.testing.assert_allclose(pos2, pos, atol=0)


def pinocchio_rows(path):
    return len([ln for ln in path.read_text().splitlines() if ln.strip()])


def test_rig_folder_of_an_auto_template_loads(given_rig, tmp_path):
    out = given_rig.save(tmp_path / "rig")
    rep = json.loads((out / "report.json").read_text())
    rep["skeleton_spec"], rep["source"] = "auto", "/nonexistent/moved.obj"
    (out / "report.json").write_text(json.dumps(rep))
    back = load_rig(out)
    assert back.skeleton.name == "human"
    np.testing.assert_allclose(back.weights, given_rig.weights, atol=1e-3)


def _node_world(g):
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}

    def world(i):
        t = np.asarray(g.nodes[i].translation or [0, 0, 0], float)
        return t if i not in parent else world(parent[i]) + t

    return {n.name: world(i) for i, n in enumerate(g.nodes) if n.mesh is None}


def _assert_sides(glb, R=None):
    import pygltflib as gl

    R = np.eye(3) if R is None else R
    pos = _node_world(gl.GLTF2().load_binary(str(glb)))
    L = [n for n in pos if n.endswith(".L")]
    Rt = [n for n in pos if n.endswith(".R")]
    assert len(L) == len(Rt) == 7 and {n[:-2] for n in L} == {n[:-2] for n in Rt}
    for n in L:  # in the rigging frame (y up, facing +z) the character's left is +x
        assert (R @ pos[n])[0] > (R @ pos[n[:-2] + ".R"])[0], n
        assert (R @ pos[n])[0] > 0, n
    assert "hand.L" in pos and "lhand" not in pos


def test_glb_bones_are_named_for_their_side(given_rig, tmp_path):
    out = given_rig.save(tmp_path / "rig")
    _assert_sides(out / "rig.glb")
    # skeleton.out keeps Pinocchio's order: lhand (row 14) is at -x for this character
    rows = np.loadtxt(out / "skeleton.out")
    assert rows[14, 1] < 0 and rows[17, 1] > 0


def test_pinocchio_test_obj_has_dot_L_at_plus_x(tmp_path):
    from conftest import require_shared

    r = rig(require_shared("corpus", "pinocchio_demo", "test.obj"), "human")
    out = r.save(tmp_path / "rig")
    _assert_sides(out / "rig.glb", np.asarray(r.report.get("rotation", np.eye(3))))


# ----------------------------------------------------------------------------------------------
# The Python API: what users pass, and a typed error naming what is expected for anything else


def test_api_accepts_arrays_and_trimesh(biped, given_rig):
    import trimesh

    J = biped.joints
    a = rig((biped.vertices, biped.faces), "human", joints=J)
    b = rig(trimesh.Trimesh(biped.vertices, biped.faces, process=False), "human", joints=J)
    np.testing.assert_allclose(a.weights, given_rig.weights, atol=1e-12)
    np.testing.assert_allclose(b.weights, given_rig.weights, atol=1e-12)


@pytest.mark.parametrize(
    "mesh, words",
    [
        (None, "mesh is None"),
        (np.zeros((4, 3)), "got ndarray"),
        (42, "got int"),
        ("", "is a directory"),
    ],
)
def test_api_bad_meshes_are_rig_errors(mesh, words):
    with pytest.raises(RigError, match=words):
        rig(mesh, "human")


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"hints": {"lhand": "left"}}, "hint for 'lhand' must be"),
        ({"hints": {"lhand": (0, 0)}}, "hint for 'lhand' must be"),
        ({"hints": {"lhand": ((0, 0, 0), -1)}}, "radius > 0"),
        ({"hints": {"nosuch": (0, 0, 0)}}, "unknown joint 'nosuch'"),
        ({"hints": [1, 2]}, "hints must be a dict"),
        ({"beam_width": "wide"}, "beam_width must be an integer"),
        ({"beam_width": -1}, "beam_width must be an integer >= 0"),
        ({"beam_width": 10**9}, "beam_width must be at most"),
        ({"rotate": ("w", 90)}, "rotation axis"),
        ({"rotate": np.eye(2)}, "rotate must be"),
        ({"up": "+q"}, "axis must be one of"),
        ({"config": 3.5}, "config must be a TOML path"),
    ],
)
def test_api_bad_options_are_rig_errors_before_any_work(biped, kwargs, words):
    with pytest.raises(RigError, match=words):
        rig((biped.vertices, biped.faces), "human", **kwargs)


def test_deform_checks_the_pose(given_rig):
    J = given_rig.skeleton.n_joints
    with pytest.raises(RigError, match=f"\\(\\.\\.\\., {J}, 3\\) axis-angle"):
        given_rig.deform(np.zeros((J - 1, 3)))
    with pytest.raises(RigError, match="non-finite"):
        given_rig.deform(np.full((J, 3), np.nan))
    with pytest.raises(RigError, match="per-joint rotations"):
        given_rig.deform(object())
    with pytest.raises(RigError, match="unknown skinning method"):
        given_rig.deform(np.zeros((J, 3)), method="magic")
    assert given_rig.deform(np.zeros((2, J, 3))).shape == (2, given_rig.mesh.n_vertices, 3)


def test_a_killed_save_leaves_no_output_and_the_next_save_cleans_up(given_rig, tmp_path):
    # What a kill during the save leaves: the hidden temporary folder beside the output.
    stale = tmp_path / ".rigjax-tmp-rig-abc123"
    stale.mkdir()
    (stale / "skeleton.out").write_text("partial")
    assert not (tmp_path / "rig").exists()  # nothing in --out looks like a rig
    given_rig.save(tmp_path / "rig")
    assert not stale.exists()
    assert (tmp_path / "rig" / "report.json").is_file()
    # Saving into a folder that holds the user's own files keeps them.
    (tmp_path / "rig" / "notes.txt").write_text("mine")
    given_rig.save(tmp_path / "rig")
    assert (tmp_path / "rig" / "notes.txt").read_text() == "mine"
    assert not list(tmp_path.glob(".rigjax-tmp-*"))
