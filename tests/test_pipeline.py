"""End to end: the Python API (rig, Rig, save/load), the CLI and its error handling."""

import json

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
