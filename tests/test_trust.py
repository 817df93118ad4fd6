"""Rigs a user can trust, end to end: the frame found, the template chosen, a verdict on every rig."""

import json

import numpy as np
import pytest

from rigjax import cli, procedural
from rigjax.errors import RigError
from rigjax.orient import axis_rotations, frame_rotation
from rigjax.pipeline import rig

#: z up, facing +x (Blender-style export of a character facing the +x axis).
Q_ZUP = frame_rotation(up="+z", forward="+x").T  # template frame -> this frame


@pytest.fixture(scope="module")
def biped():
    return procedural.make_biped(seed=4)


@pytest.fixture(scope="module")
def quadruped():
    return procedural.make_quadruped(seed=4)


def _height(ch) -> float:
    return float(np.ptp(ch.vertices[:, 1]))


def test_the_frame_is_found_without_rotate(biped):
    V = biped.vertices @ Q_ZUP.T
    r = rig((V, biped.faces), "human")
    o = r.report["orientation"]
    assert o["source"] == "auto"
    # The frame found maps this mesh back to the template's: R @ Q_ZUP is the identity up to yaw.
    RQ = np.asarray(o["R"]) @ Q_ZUP
    assert RQ[1, 1] > 0.99  # up is up
    assert RQ[2, 2] > 0.9  # facing +z (within about 25 degrees of yaw)
    err = np.linalg.norm(r.joints - biped.joints @ Q_ZUP.T, axis=1).max() / _height(biped)
    assert err < 0.08
    assert r.report["discrete"]["optimal"] is True
    assert r.report["verdict"]["status"] == "ok", r.report["verdict"]["reasons"]


def test_a_turned_character_rigs_like_the_upright_one(biped):
    # Turned by an axis frame and 13 degrees about its up axis: the mirror plane's snap undoes the
    # turn and the mesh is discretized in the snapped frame, so the rig is the upright one's.
    from rigjax.orient import yaw

    T = Q_ZUP @ yaw(13.0)  # template frame -> this frame
    up = rig((biped.vertices, biped.faces), "human", up="+y", forward="+z")
    r = rig((biped.vertices @ T.T, biped.faces), "human")
    o = r.report["orientation"]
    assert abs(o["mirror"]["snap_degrees"] - 13.0) < 1.0 and o["mirror"]["used"]
    assert abs(np.asarray(o["mirror"]["normal"]) @ T[:, 0]) > 0.999  # the lateral axis, input frame
    assert np.degrees(np.arccos((np.trace(np.asarray(o["R"]) @ T) - 1) / 2)) < 1.0
    err = np.linalg.norm(r.joints - up.joints @ T.T, axis=1).max() / _height(biped)
    assert err < 0.01, err
    # The frame search's penalty (what the template choice compares) is the upright mesh's too, not
    # that of the turned mesh's graph turned back (30% higher here).
    assert abs(o["penalty"] - up.report["discrete"]["penalty"]) < 0.1 * up.report["discrete"]["penalty"]


def test_a_snap_from_an_overruled_plane_is_undone(biped, monkeypatch):
    # A wrong clear plane (the biped's front/back one, turned 7 degrees about its up axis) snaps the
    # mesh, the frames across it fit far worse than the upright one, and the search is made again
    # on the mesh as given: the same frame and penalty as with no mirror plane at all.
    import dataclasses

    import rigjax.pipeline as P
    from rigjax.orient import MirrorPlane, yaw
    from rigjax.params import default_options

    wrong = MirrorPlane(normal=yaw(7.0) @ np.array([0.0, 0.0, 1.0]), offset=0.5, residual=0.001)
    monkeypatch.setattr(P, "mirror_plane", lambda *a, **k: wrong)
    r = rig((biped.vertices, biped.faces), "human")
    opts = default_options()
    no_plane = dataclasses.replace(opts, orient=dataclasses.replace(opts.orient, mirror_max_residual=0.0))
    plain = rig((biped.vertices, biped.faces), "human", config=no_plane)
    o = r.report["orientation"]
    assert o["mirror"]["overruled"] and not o["mirror"]["used"] and o["mirror"]["snap_degrees"] == 0.0
    np.testing.assert_allclose(o["R"], plain.report["orientation"]["R"], atol=1e-9)
    assert o["penalty"] == plain.report["orientation"]["penalty"]


def test_up_and_forward_name_the_frame(biped):
    V = biped.vertices @ Q_ZUP.T
    r = rig((V, biped.faces), "human", up="+z", forward="+x")
    assert r.report["orientation"]["source"] == "given"
    np.testing.assert_allclose(r.report["rotation"], Q_ZUP.T, atol=1e-12)
    err = np.linalg.norm(r.joints - biped.joints @ Q_ZUP.T, axis=1).max() / _height(biped)
    assert err < 0.08
    with pytest.raises(RigError, match="different axes"):
        rig((V, biped.faces), "human", up="+z", forward="-z")


def test_auto_template_tells_a_quadruped_from_a_human(biped, quadruped):
    rq = rig((quadruped.vertices, quadruped.faces))
    assert rq.report["skeleton"] in ("quadruped", "horse")
    assert [t["template"] for t in rq.report["templates"]][0] == rq.report["skeleton"]
    assert len(rq.report["templates"]) == 3
    rh = rig((biped.vertices @ axis_rotations()[5].T, biped.faces))
    assert rh.report["skeleton"] == "human"
    # The horse varies the quadruped: searched only when the quadruped ranks first.
    assert {t["template"] for t in rh.report["templates"]} == {"human", "quadruped"}


def test_a_wrong_frame_given_is_doubtful(biped):
    back = rig((biped.vertices, biped.faces), "human", rotate=("y", 180.0))
    v = back.report["verdict"]
    assert v["status"] == "doubtful"
    assert any("front and back" in why or "axis" in why for why in v["reasons"]), v["reasons"]


def test_forced_wrong_limbs_are_doubtful(biped):
    J = dict(zip(biped.names, biped.joints))
    bad = rig((biped.vertices, biped.faces), "human", hints={"lhand": J["lfoot"], "rhand": J["rfoot"]})
    assert bad.report["verdict"]["status"] == "doubtful", bad.report["verdict"]


def test_strict_exit_code_and_warning(biped, tmp_path, capsys):
    mesh = tmp_path / "b.obj"
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in biped.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in biped.faces]
    mesh.write_text("\n".join(lines) + "\n")
    assert cli.main(["rig", str(mesh), "--out", str(tmp_path / "ok"), "-q", "--strict"]) == 0
    ok = json.loads((tmp_path / "ok" / "report.json").read_text())
    assert ok["skeleton"] == "human" and ok["verdict"]["status"] == "ok"
    capsys.readouterr()
    rc = cli.main(["rig", str(mesh), "--out", str(tmp_path / "bad"), "-q", "--strict", "--skeleton", "human",
                   "--rotate", "y,180"])
    err = capsys.readouterr().err
    assert rc == 3
    assert err.startswith("rigjax rig: warning: doubtful rig:") and len(err.strip().splitlines()) == 1
    assert (tmp_path / "bad" / "report.json").is_file()  # the files are still written


def test_rotate_flags_compose_in_order(biped, tmp_path):
    mesh = tmp_path / "b.obj"
    V = biped.vertices @ Q_ZUP.T
    mesh.write_text("\n".join([f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
                              + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in biped.faces]) + "\n")
    # Two flags give the product in order: the first applied first.
    rc = cli.main(["rig", str(mesh), "--out", str(tmp_path / "o"), "-q", "--skeleton", "human",
                   "--rotate", "0,0,1,90", "--rotate", "1,0,0,-90"])
    assert rc == 0
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    Rx = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    np.testing.assert_allclose(rep["rotation"], Rx @ Rz, atol=1e-12)


def test_auto_template_keeps_only_templates_with_the_hinted_joints(quadruped):
    J = dict(zip(quadruped.names, quadruped.joints))
    r = rig((quadruped.vertices, quadruped.faces), hints={"tail": J["tail"]})
    assert {t["template"] for t in r.report["templates"]} <= {"quadruped", "horse", "centaur"}
    assert r.report["skeleton"] in ("quadruped", "horse")


def test_auto_template_prunes_the_losers_frames_without_changing_the_choice(biped, monkeypatch):
    """A later template's frames that cannot come near the best so far are not searched: the
    frame, template, penalty and verdict inputs are those of the full search."""
    from rigjax import pipeline
    from rigjax.params import default_options
    from rigjax.skeleton import load_skeleton

    opts = default_options()
    m = pipeline.as_mesh((biped.vertices @ axis_rotations()[5].T, biped.faces), opts.normalize)
    templates = [load_skeleton(t) for t in opts.template.candidates]

    def choose():
        report: dict = {}
        skel, R, _, _, choice = pipeline._choose_frame_and_template(
            m, templates, True, None, opts, None, pipeline._Stages(False), report)
        return skel.name, R, choice, report

    pruned = choose()
    with monkeypatch.context() as mp:
        mp.setattr(pipeline, "relevant_below", lambda *a, **k: np.inf)
        full = choose()
    assert pruned[0] == full[0] == "human"
    np.testing.assert_array_equal(pruned[1], full[1])
    assert pruned[2]["front_score"] == full[2]["front_score"]
    assert pruned[2]["axis_gap"] == full[2]["axis_gap"]
    rows = {r["template"]: r for r in pruned[3]["templates"]}
    rows_full = {r["template"]: r for r in full[3]["templates"]}
    assert rows["human"]["penalty"] == rows_full["human"]["penalty"] and "searched_below" not in rows["human"]
    q = rows["quadruped"]
    assert q["searched_below"] > rows["human"]["penalty"] and "searched_below" not in rows_full["quadruped"]
    assert q["penalty"] >= q["searched_below"] and rows_full["quadruped"]["penalty"] >= q["searched_below"]
