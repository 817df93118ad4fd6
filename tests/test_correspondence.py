"""Automatic template -> artist joint correspondence: exact synthetic skeletons (named Mixamo-like and
Quaternius-like, unnamed joint_N with geometry only, other facings), the hand-written dev maps, and the
ground-truth loaders for corpora without a correspondence config."""

import json
import sys

import numpy as np
import pytest
from conftest import ROOT, SHARED

from rigjax import evaluate as ev
from rigjax._config import packaged, read_toml
from rigjax.correspondence import (
    HUMAN_JOINTS,
    QUADRUPED_JOINTS,
    auto_correspondence,
    frame_rotation,
    name_tokens,
)

sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_correspondence  # noqa: E402

# ----------------------------------------------------------------------------- synthetic skeletons


def _skeleton(rows):
    """rows: (name, parent name or None, (x, y, z)) -> names, parents, positions."""
    names = [r[0] for r in rows]
    parents = np.array([names.index(r[1]) if r[1] else -1 for r in rows])
    return names, parents, np.array([r[2] for r in rows], dtype=float)


def _mixamo():
    """A +z-facing Mixamo-style human: 'Left*' joints at +x (the anatomical left)."""
    p = "mixamorig:"
    rows = [(p + "Hips", None, (0, 1.0, 0)), (p + "Spine", p + "Hips", (0, 1.1, 0)),
            (p + "Spine1", p + "Spine", (0, 1.25, 0)), (p + "Spine2", p + "Spine1", (0, 1.4, 0)),
            (p + "Neck", p + "Spine2", (0, 1.55, 0)), (p + "Head", p + "Neck", (0, 1.65, 0)),
            (p + "HeadTop_End", p + "Head", (0, 1.85, 0))]
    for side, s in (("Left", 1), ("Right", -1)):
        n = p + side
        rows += [(n + "Shoulder", p + "Spine2", (0.05 * s, 1.45, 0)),
                 (n + "Arm", n + "Shoulder", (0.15 * s, 1.45, 0)),
                 (n + "ForeArm", n + "Arm", (0.4 * s, 1.45, 0)),
                 (n + "Hand", n + "ForeArm", (0.65 * s, 1.45, 0)),
                 (n + "HandMiddle1", n + "Hand", (0.72 * s, 1.45, 0)),
                 (n + "HandIndex1", n + "Hand", (0.72 * s, 1.45, 0.03)),
                 (n + "UpLeg", p + "Hips", (0.1 * s, 0.95, 0)),
                 (n + "Leg", n + "UpLeg", (0.1 * s, 0.5, 0.01)),
                 (n + "Foot", n + "Leg", (0.1 * s, 0.08, 0)),
                 (n + "ToeBase", n + "Foot", (0.1 * s, 0.02, 0.12)),
                 (n + "Toe_End", n + "ToeBase", (0.1 * s, 0.02, 0.2))]
    return _skeleton(rows)


MIXAMO_EXPECTED = {
    "hips": "Hips", "back": "Spine", "shoulders": "Spine2", "head": "Head",
    "lthigh": "RightUpLeg", "lknee": "RightLeg", "lankle": "RightFoot", "lfoot": "RightToeBase",
    "rthigh": "LeftUpLeg", "rknee": "LeftLeg", "rankle": "LeftFoot", "rfoot": "LeftToeBase",
    "lshoulder": "RightArm", "lelbow": "RightForeArm", "lhand": "RightHand",
    "rshoulder": "LeftArm", "relbow": "LeftForeArm", "rhand": "LeftHand",
}


def _strip(m):
    return {k: (None if v is None else v.split(":")[-1]) for k, v in m.items()}


def test_name_tokens():
    assert name_tokens("mixamorig:LeftUpLeg") == ["left", "up", "leg"]
    assert name_tokens("Bip01 L Thigh") == ["bip", "01", "l", "thigh"]
    assert name_tokens("LThigh") == ["l", "thigh"]
    assert name_tokens("IKFrontRight") == ["ik", "front", "right"]
    assert name_tokens("Bone.003_end") == ["bone", "003", "end"]


def test_frame_rotation_axes():
    for up, facing in (("+y", "+z"), ("+y", "+x"), ("+y", "-z"), ("+z", "-y"), ("-x", "+y")):
        R = frame_rotation(up, facing)
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R @ ev.axis_vector(up), [0, 1, 0])
        assert np.allclose(R @ ev.axis_vector(facing), [0, 0, 1])
    # the dev configs' hand-written rotation for +x-facing models
    assert np.allclose(frame_rotation("+y", "+x"), [[0, 0, -1], [0, 1, 0], [1, 0, 0]])
    with pytest.raises(ValueError):
        frame_rotation("+y", "-y")


def test_mixamo_like_human_sides_and_parts():
    names, par, P = _mixamo()
    m = auto_correspondence(names, par, P, "human")
    assert set(m) == set(HUMAN_JOINTS)
    assert _strip(m) == MIXAMO_EXPECTED


def test_other_facing_gives_the_same_map():
    names, par, P = _mixamo()
    want = auto_correspondence(names, par, P, "human")
    for up, facing in (("+y", "+x"), ("+y", "-z"), ("+z", "-y")):
        Pf = P @ frame_rotation(up, facing)  # the same character, facing `facing`
        assert auto_correspondence(names, par, Pf, "human", up=up, facing=facing) == want
    # told the wrong facing (+z for a +x-facing copy), the arms are no longer lateral: the map changes
    Pf = P @ frame_rotation("+y", "-z")
    assert auto_correspondence(names, par, Pf, "human") != want


def test_side_comes_from_geometry_not_names():
    """Rigs that name sides from the viewer (Godot's l-/r-): the map follows the positions."""
    names, par, P = _mixamo()
    swap = [n.replace("Left", "#").replace("Right", "Left").replace("#", "Right") for n in names]
    m = _strip(auto_correspondence(swap, par, P, "human"))
    flip = {k: (v.replace("Left", "#").replace("Right", "Left").replace("#", "Right") if v else v)
            for k, v in MIXAMO_EXPECTED.items()}
    assert m == flip


def test_quaternius_like_human_ik_feet_and_controls():
    rows = [("Root", None, (0, 0, 0)), ("Body", "Root", (0, 0.95, 0)), ("Hips", "Body", (0, 0.9, 0)),
            ("Abdomen", "Hips", (0, 1.05, 0)), ("Torso", "Abdomen", (0, 1.35, 0)),
            ("Neck", "Torso", (0, 1.5, 0)),
            ("Head", "Neck", (0, 1.6, 0))]
    for sd, s in (("L", 1), ("R", -1)):
        rows += [(f"Shoulder.{sd}", "Torso", (0.08 * s, 1.4, 0)),
                 (f"UpperArm.{sd}", f"Shoulder.{sd}", (0.15 * s, 1.42, 0)),
                 (f"LowerArm.{sd}", f"UpperArm.{sd}", (0.4 * s, 1.42, 0)),
                 (f"Hand.{sd}", f"LowerArm.{sd}", (0.62 * s, 1.42, 0)),
                 (f"UpperLeg.{sd}", "Body", (0.12 * s, 0.95, 0)),
                 (f"LowerLeg.{sd}", f"UpperLeg.{sd}", (0.12 * s, 0.5, 0)),
                 (f"Foot.{sd}", "Root", (0.12 * s, 0.03, 0)),
                 (f"PoleTarget.{sd}", "Root", (0.12 * s, 0.5, 1.0))]
    names, par, P = _skeleton(rows)
    m = auto_correspondence(names, par, P, "human")
    assert m == {
        "hips": "Hips", "back": "Abdomen", "shoulders": "Torso", "head": "Head",
        "lthigh": "UpperLeg.R", "lknee": "LowerLeg.R", "lankle": "Foot.R", "lfoot": None,
        "rthigh": "UpperLeg.L", "rknee": "LowerLeg.L", "rankle": "Foot.L", "rfoot": None,
        "lshoulder": "UpperArm.R", "lelbow": "LowerArm.R", "lhand": "Hand.R",
        "rshoulder": "UpperArm.L", "relbow": "LowerArm.L", "rhand": "Hand.L",
    }


def _unnamed_human(rng):
    """A joint_N human (geometry only), joints in a shuffled order; returns (names, parents, P, truth)."""
    rows = [("hips", None, (0, 1.0, 0)), ("back", "hips", (0, 1.15, 0)), ("shoulders", "back", (0, 1.4, 0)),
            ("neck", "shoulders", (0, 1.5, 0)), ("head", "neck", (0, 1.6, 0))]
    for t, s in (("l", -1), ("r", 1)):  # template l* at -x
        rows += [(t + "shoulder", "shoulders", (0.1 * s, 1.4, 0)),
                 (t + "elbow", t + "shoulder", (0.35 * s, 1.4, 0)),
                 (t + "hand", t + "elbow", (0.6 * s, 1.4, 0)), (t + "thigh", "hips", (0.1 * s, 0.95, 0)),
                 (t + "knee", t + "thigh", (0.1 * s, 0.5, 0.02)),
                 (t + "ankle", t + "knee", (0.1 * s, 0.08, 0)),
                 (t + "foot", t + "ankle", (0.1 * s, 0.02, 0.12))]
    order = rng.permutation(len(rows))
    label = {rows[i][0]: f"joint_{k}" for k, i in enumerate(order)}
    shuffled = [(label[rows[i][0]], label.get(rows[i][1]), rows[i][2]) for i in order]
    names, par, P = _skeleton(shuffled)
    return names, par, P, {t: label[t] for t in HUMAN_JOINTS}


def test_unnamed_human_from_geometry_only():
    rng = np.random.default_rng(0)
    for _ in range(3):
        names, par, P, truth = _unnamed_human(rng)
        assert auto_correspondence(names, par, P, "human") == truth
        # facing +x with +y up: the same character turned, told so
        R = frame_rotation("+y", "+x")
        assert auto_correspondence(names, par, P @ R, "human", facing="+x") == truth


def test_limbs_ending_at_elbow_and_knee_use_their_end_leaves():
    rows = [("Hips", None, (0, 1.0, 0)), ("Chest", "Hips", (0, 1.4, 0)), ("Head", "Chest", (0, 1.6, 0))]
    for sd, s in (("L", 1), ("R", -1)):
        rows += [(f"Arm.{sd}", "Chest", (0.15 * s, 1.4, 0)),
                 (f"Forearm.{sd}", f"Arm.{sd}", (0.4 * s, 1.4, 0)),
                 (f"Forearm.{sd}_end", f"Forearm.{sd}", (0.62 * s, 1.4, 0)),
                 (f"Thigh.{sd}", "Hips", (0.1 * s, 0.95, 0)),
                 (f"Shin.{sd}", f"Thigh.{sd}", (0.1 * s, 0.5, 0)),
                 (f"Shin.{sd}_end", f"Shin.{sd}", (0.1 * s, 0.05, 0))]
    names, par, P = _skeleton(rows)
    m = auto_correspondence(names, par, P, "human")
    assert (m["lhand"], m["rhand"], m["lankle"], m["rankle"]) == ("Forearm.R_end", "Forearm.L_end",
                                                                  "Shin.R_end", "Shin.L_end")
    assert m["lfoot"] is None and m["back"] is None


def _quadruped():
    """An unnamed cat-like quadruped in the template frame (faces +z), with its true map."""
    rows = [("hips", None, (0, 1.0, -0.6)), ("back", "hips", (0, 1.02, -0.05)),
            ("shoulders", "back", (0, 1.0, 0.5)),
            ("neck", "shoulders", (0, 1.1, 0.8)), ("head", "neck", (0, 1.3, 1.0)),
            ("tail1", "hips", (0, 1.05, -0.8)), ("tail", "tail1", (0, 1.1, -1.0))]
    for t, s in (("l", -1), ("r", 1)):
        rows += [(t + "shoulder", "shoulders", (0.2 * s, 0.85, 0.6)),
                 (t + "fknee", t + "shoulder", (0.2 * s, 0.45, 0.62)),
                 (t + "ffoot", t + "fknee", (0.2 * s, 0.03, 0.6)),
                 (t + "thigh", "hips", (0.22 * s, 0.85, -0.6)),
                 (t + "hknee", t + "thigh", (0.22 * s, 0.45, -0.65)),
                 (t + "hfoot", t + "hknee", (0.22 * s, 0.03, -0.6))]
    names = [f"Bone.{i:03d}" for i in range(len(rows))]
    label = {r[0]: n for r, n in zip(rows, names)}
    _, par, P = _skeleton(rows)
    return names, par, P, {t: label[t] for t in QUADRUPED_JOINTS}


def test_unnamed_quadruped_front_back_tail_and_facing():
    names, par, P, truth = _quadruped()
    assert auto_correspondence(names, par, P, "quadruped") == truth
    R = frame_rotation("+y", "+x")
    assert auto_correspondence(names, par, P @ R, "quadruped", facing="+x") == truth


def test_bad_inputs():
    names, par, P = _mixamo()
    with pytest.raises(ValueError):
        auto_correspondence(names, par, P, "spider")
    with pytest.raises(ValueError):
        auto_correspondence(names, par[:-1], P, "human")
    with pytest.raises(ValueError):
        auto_correspondence(names, par, P, "human", facing="+q")


# ----------------------------------------------------------------------------- the dev maps


def test_auto_map_reproduces_the_hand_written_dev_maps():
    if not (SHARED / "corpus" / "rigged_more").is_dir():
        pytest.skip("needs ../shared/corpus/rigged_more and rigged (the dev ground truths; not present)")
    rows = [bench_correspondence.compare(read_toml(p), SHARED) for p in bench_correspondence.dev_configs()]
    assert len(rows) >= 20
    bad_ends = [(r["model"], r["diffs"]) for r in rows if r["end_agree"] < r["end_total"]]
    assert not bad_ends
    agree, total = sum(r["agree"] for r in rows), sum(r["total"] for r in rows)
    assert agree >= 0.98 * total, [(r["model"], r["diffs"]) for r in rows if r["diffs"]]


def test_dev_configs_leave_out_the_test_models():
    stems = {p.stem for p in bench_correspondence.dev_configs()}
    assert stems and not stems & {"rigged_figure", "makehuman_base", "robot_expressive", "quaternius_alpaca",
                                  "quaternius_deer"}
    assert all(packaged("correspondence", s + ".toml").exists() for s in stems)


# ----------------------------------------------------------------------------- loaders


def _write_rigged(folder, names, par, P, facing_row):
    folder.mkdir(parents=True)
    js = [{"name": n, "parent": (names[p] if p >= 0 else None), "bind_world": list(map(float, x)),
           "has_weights": True} for n, p, x in zip(names, par, P)]
    (folder / "M.skeleton.json").write_text(json.dumps({"skins": [{"joints": js}]}))
    V = np.vstack([P + [0.01, 0, 0], P - [0.01, 0, 0]])
    (folder / "M.bind.obj").write_text("".join(f"v {a} {b} {c}\n" for a, b, c in V))
    W = np.zeros((len(V), len(names)))
    W[np.arange(len(V)), np.tile(np.arange(len(names)), 2)] = 1.0
    np.savez(folder / "m.weights.npz", weights=W, joint_names=np.array(names))
    (folder.parent / "SOURCES.md").write_text(
        "intro\n\n| folder | class | licence | facing / up | pose |\n|---|---|---|---|---|\n"
        f"| {folder.name} | humanoid | CC0 | {facing_row} | T |\n| other_one | other | CC0 | +Z / +Y | x |\n")


def test_sources_table_and_auto_ground_truth(tmp_path):
    names, par, P = _mixamo()
    R = frame_rotation("+y", "+x")
    _write_rigged(tmp_path / "corpus" / "man", names, par, P @ R, "+X / +Y")
    table = ev.sources_table(tmp_path / "corpus")
    assert table == {"man": {"class": "humanoid", "facing": "+x", "up": "+y"},
                     "other_one": {"class": "other", "facing": "+z", "up": "+y"}}
    gt = ev.load_auto_ground_truth("man", tmp_path / "corpus")
    assert gt.template == "human" and gt.has_weights
    assert np.allclose(gt.input_rotation, R)
    assert _strip(gt.correspondence) == MIXAMO_EXPECTED
    assert list(gt.all_parents) == list(par) and gt.names == tuple(names)
    with pytest.raises(ev.ConfigError):
        ev.load_auto_ground_truth("missing", tmp_path / "corpus")


def test_modelsresource_case_without_weights(tmp_path):
    names, par, P = _mixamo()
    names = [n.split(":")[-1] for n in names]
    lines = [f"joints {n} {x} {y} {z}" for n, (x, y, z) in zip(names, P)] + [f"root {names[0]}"]
    lines += [f"hier {names[p]} {n}" for n, p in zip(names, par) if p >= 0]
    lines += ["skin 0 Hips 1.0"]
    (tmp_path / "7_gt_skeleton.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "7_ori.obj").write_text("v 0 0 0\nv 0.5 2 0.1\nv -0.7 1 0\nf 1 2 3\n")
    case = {"id": "7", "file": "7_ori.obj", "gt_skeleton": "7_gt_skeleton.txt", "template": "human",
            "faces_toward": "+z", "up": "+y"}
    (tmp_path / "cases.json").write_text(json.dumps({"cases": [case, {"id": "8", "gt_skeleton": None}]}))
    n2, p2, P2 = ev.read_rignet_skeleton(tmp_path / "7_gt_skeleton.txt")
    assert n2 == names and list(p2) == list(par) and np.allclose(P2, P)
    gt = ev.load_modelsresource_case("7", tmp_path)
    assert not gt.has_weights and gt.names == tuple(names) and len(gt.joints) == len(names)
    assert gt.L == pytest.approx(2.0) and gt.input_rotation is None and gt.template == "human"
    assert _strip(gt.correspondence) == MIXAMO_EXPECTED
    with pytest.raises(ev.ConfigError):
        ev.load_modelsresource_case("8", tmp_path)
    # scoring: the joints themselves score 0, and no skin metrics without ground-truth weights
    res = ev.evaluate_rig(gt.joints, gt.parents, list(gt.names), np.ones((3, len(names) - 1)), gt)
    assert res["cd_j2j"] == pytest.approx(0.0) and res["skin"] is None
