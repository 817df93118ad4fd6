"""Evaluation metrics: synthetic cases, the correspondence configs, and the original program's
scores on the rigged dev models (../shared/reference/pinocchio_on_rigged/*/rigeval.json)."""

import json
import tomllib
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import CORPUS, ROOT, SHARED, require_shared

from rigjax import evaluate as ev
from rigjax import metrics
from rigjax._config import packaged
from rigjax.errors import ConfigError, EmbeddingError, RigError
from rigjax.skeleton import load_skeleton

# ----------------------------------------------------------------------------- synthetic


def test_cd_j2j_known_values():
    P = np.array([[0.0, 0, 0], [1, 0, 0]])
    G = np.array([[0.0, 0, 0], [1, 0.5, 0], [3, 0, 0]])
    # P -> G: 0, 0.5 (mean 0.25); G -> P: 0, 0.5, 2 (mean 2.5/3)
    expect = 0.5 * (0.25 + 2.5 / 3) / 2.0 * 100
    assert ev.cd_j2j(P, G, 2.0) == pytest.approx(expect)
    assert ev.cd_j2j(G, G, 1.0) == 0.0


def test_cd_j2b_segments_not_samples():
    # GT: one vertical bone 0..1; prediction: a bone beside it at distance 0.1, shorter
    G = np.array([[0.0, 0, 0], [0, 1, 0]])
    P = np.array([[0.1, 0.2, 0], [0.1, 0.6, 0]])
    par = np.array([-1, 0])
    # P joints -> G segment: 0.1 each; G joints -> P segment: |(0,0)-(0.1,0.2)|, |(0,1)-(0.1,0.6)|
    d2 = (np.hypot(0.1, 0.2) + np.hypot(0.1, 0.4)) / 2
    assert ev.cd_j2b(P, par, G, par, 1.0) == pytest.approx(100 * 0.5 * (0.1 + d2))


def test_cd_b2b_parallel_bones_and_sampling():
    G = np.array([[0.0, 0, 0], [0, 1, 0]])
    P = G + [0.05, 0, 0]
    par = np.array([-1, 0])
    # aligned samples: every nearest neighbour is 0.05 away
    assert ev.cd_b2b(P, par, G, par, 1.0, step=0.01) == pytest.approx(5.0)
    S = ev.sample_bones(G, par, 0.25)
    assert len(S) == 5 and np.allclose(S[0], G[0]) and np.allclose(S[-1], G[1])
    assert ev.cd_b2b(G, par, G, par, 1.0) == pytest.approx(0.0)


def test_mapped_joint_error_and_unresolved():
    pj = np.array([[0.0, 0, 0], [0, 1, 0], [1, 1, 0]])
    gj = np.array([[0.0, 0.1, 0], [0, 1, 0.3]])
    corr = {"hips": "g0", "head": "g1", "hand": None, "tail": "missing"}
    m = ev.mapped_joint_error(pj, ["hips", "head", "hand"], gj, ["g0", "g1"], corr, 2.0)
    assert m["per_joint"] == pytest.approx({"hips": 5.0, "head": 15.0})
    assert m["mean"] == pytest.approx(10.0) and m["argmax"] == "head" and m["n"] == 2
    assert sorted(m["unresolved"]) == ["hand", "tail"]


def test_filter_weights_thresholds():
    W = np.array([[0.5, 0.3, 0.0005, 0.15, 0.0495], [0.0, 0.0, 0.0, 0.0, 0.0]])
    F = ev.filter_weights(W, 1e-3, 0.35)  # keep >= 0.175 and >= 1e-3
    assert np.allclose(F[0], [0.625, 0.375, 0, 0, 0])
    assert np.allclose(F[1], 0)


def _chain_case():
    """A straight 3-joint chain along y with vertices next to it, weighted to the nearer bone."""
    gj = np.array([[0.0, 0, 0], [0, 1, 0], [0, 2, 0]])
    gpar = np.array([-1, 0, 1])
    y = np.linspace(0.05, 1.95, 20)
    V = np.stack([np.full_like(y, 0.2), y, np.zeros_like(y)], 1)
    GW = np.zeros((len(y), 3))
    GW[y < 1, 0] = 1.0  # joint 0 carries the lower bone (glTF convention)
    GW[y >= 1, 1] = 1.0
    return gj, gpar, V, GW


def test_skin_metrics_perfect_and_wrong():
    gj, gpar, V, GW = _chain_case()
    pj, ppar = gj + [0.01, 0, 0], gpar  # Pinocchio: bone b = joint b+1 -> parent
    PW = GW[:, :2].copy()  # bone 0 = lower segment, bone 1 = upper
    for mode in ("pred2gt", "mutual"):
        s = ev.skin_metrics(PW, pj, ppar, GW, gj, gpar, vertices=V, mode=mode)
        assert s["precision"] == 1.0 and s["recall"] == 1.0 and s["avg_l1"] == pytest.approx(0.0)
    assert ev.skin_metrics(PW, pj, ppar, GW, gj, gpar)["pred_to_gt"] == {0: "0", 1: "1"}
    bad = PW[:, ::-1]  # every vertex on the wrong bone
    s = ev.skin_metrics(bad, pj, ppar, GW, gj, gpar, vertices=V)
    assert s["precision"] == 0.0 and s["recall"] == 0.0 and s["avg_l1"] == pytest.approx(2.0)


def test_skin_metrics_mutual_groups_merge():
    gj, gpar, V, GW = _chain_case()
    # one predicted bone over the whole chain: pred2gt reaches one carrier, mutual groups both
    pj, ppar = np.array([[0.0, 0, 0], [0, 2, 0]]), np.array([-1, 0])
    PW = np.ones((len(V), 1))
    p = ev.skin_metrics(PW, pj, ppar, GW, gj, gpar, vertices=V, gt_names=["a", "b", "c"])
    assert len(p["gt_carriers_unreached"]) == 1 and p["recall"] == pytest.approx(0.5)
    m = ev.skin_metrics(PW, pj, ppar, GW, gj, gpar, vertices=V, mode="mutual", gt_names=["a", "b", "c"])
    assert m["groups"] == [{"pred_bones": [0], "gt": ["a", "b"]}]
    assert m["precision"] == 1.0 and m["recall"] == 1.0


def test_skin_metrics_rejects_bad_shapes():
    gj, gpar, V, GW = _chain_case()
    with pytest.raises(RigError):
        ev.skin_metrics(GW, gj, gpar, GW, gj, gpar)  # 3 columns for 2 bones
    with pytest.raises(RigError):
        ev.skin_metrics(GW[:5, :2], gj, gpar, GW, gj, gpar)


def _synthetic_gt():
    gj, gpar, V, GW = _chain_case()
    return ev.GroundTruth(
        model="chain", mesh_path=ROOT / "chain.obj", vertices=V, joints=gj, parents=gpar,
        names=("a", "b", "c"), weighted=GW.max(0) > 0, weights=GW, template="human",
        correspondence={"hips": "a", "back": "b"}, L=2.0, all_names=("a", "b", "c"), all_joints=gj,
    )


def test_evaluate_rig_and_table():
    gt = _synthetic_gt()
    res = ev.evaluate_rig(gt.joints, gt.parents, ["hips", "back", "x"], gt.weights[:, :2], gt)
    assert res["cd_j2j"] == 0.0 and res["cd_j2b"] == 0.0 and res["cd_b2b"] == pytest.approx(0.0)
    assert res["mapped"]["mean"] == 0.0 and res["skin"]["precision"] == 1.0
    assert res["n_gt_bones"] == 2 and res["skin_mutual"]["recall"] == 1.0
    table = ev.format_table([
        {"model": "chain", "status": "ok", **res},
        {"model": "broken", "status": "FAILED EmbeddingError: no embedding"},
    ])
    lines = table.splitlines()
    assert len(lines) == 4 and "0.00" in lines[2] and lines[2].rstrip().endswith("ok")
    assert "FAILED EmbeddingError: no embedding" in lines[3] and " - " in lines[3]
    with pytest.raises(RigError):
        ev.evaluate_rig(np.full((3, 3), np.nan), gt.parents, ["a", "b", "c"], None, gt)


def test_run_eval_rows_and_failures(monkeypatch, capsys, tmp_path):
    from rigjax import pipeline

    gt = _synthetic_gt()
    tilt = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    monkeypatch.setattr(ev, "splits", lambda: {"dev": {"rigged": ["good", "bad", "odd", "tilted"]}})

    def fake_gt(model, shared=None, params=None):
        if model == "odd":
            return ev.GroundTruth(**{**gt.__dict__, "model": "odd", "template": None})
        if model == "tilted":
            return ev.GroundTruth(**{**gt.__dict__, "model": "tilted", "input_rotation": tilt})
        return gt

    def fake_rig(mesh, skeleton, config=None, rotate=None):
        assert skeleton == "human"
        fake_rig.rotations.append(np.asarray(rotate))
        if fake_rig.calls == 1:
            fake_rig.calls += 1
            raise EmbeddingError("no embedding fits")
        fake_rig.calls += 1
        # the mesh welded 20 input vertices into 10 (pairs): weights per mesh vertex
        idx = np.arange(20) // 2
        w = gt.weights[::2, :2]
        return SimpleNamespace(joints=gt.joints + [0.1, 0, 0], parents=gt.parents,
                               names=("hips", "back", "x"), weights=w,
                               mesh=SimpleNamespace(input_to_mesh=idx))

    fake_rig.calls = 0
    fake_rig.rotations = []
    monkeypatch.setattr(ev, "split_ground_truth", fake_gt)
    monkeypatch.setattr(pipeline, "rig", fake_rig)
    out = tmp_path / "rows.json"
    rc = ev.run_eval("dev", out=out, shared=tmp_path)
    text = capsys.readouterr().out
    assert rc == 1
    assert "FAILED EmbeddingError: no embedding fits" in text and "skipped" in text
    rows = json.loads(out.read_text())
    assert [r["model"] for r in rows] == ["good", "bad", "odd", "tilted"]
    assert [r["status"] for r in rows][0] == "ok" and rows[3]["status"] == "ok"
    assert rows[0]["cd_j2j"] == pytest.approx(5.0)  # 0.1 / L=2 in %
    assert rows[0]["skin"]["n_valid_vertices"] == 20
    # upright as the correspondence says: its rotation, else the frame as given (no frame search)
    assert len(fake_rig.rotations) == 3
    np.testing.assert_array_equal(fake_rig.rotations[0], np.eye(3))
    np.testing.assert_array_equal(fake_rig.rotations[2], tilt)


def _write_test_corpora(root):
    """A shared root with a fake ``rigged_test/SOURCES.md`` and ``modelsresource/cases.json``."""
    rt = root / "corpus" / "rigged_test"
    rt.mkdir(parents=True)
    (rt / "SOURCES.md").write_text(
        "# models\n\n| folder | class | facing / up | notes |\n|---|---|---|---|\n"
        "| `zed_walker` | humanoid | +Z / +Y | x |\n| `bug` | insect | +Z / +Y | x |\n"
        "| `ant_dog` | quadruped | +X / +Z | x |\n"
    )
    for m in ("zed_walker", "bug", "ant_dog"):
        (rt / m).mkdir()
    mr = root / "corpus" / "modelsresource"
    mr.mkdir()
    cases = [
        {"id": "7", "template": "human", "gt_skeleton": "7_gt_skeleton.txt", "file": "7_ori.obj"},
        {"id": "8", "template": "none", "gt_skeleton": "8_gt_skeleton.txt", "file": "8_ori.obj"},
        {"id": "9", "template": "quadruped", "file": "9_ori.obj"},  # no ground-truth skeleton
        {"id": "10", "template": "quadruped", "gt_skeleton": "10_gt_skeleton.txt", "file": "10_ori.obj"},
    ]
    (mr / "cases.json").write_text(json.dumps({"cases": cases}))
    (mr / "7_ori.obj").write_text("v 0 0 0\n" * 50)


def _configs_by_corpus():
    """{corpus: sorted models with a template}, read straight from the packaged config files."""
    out = {}
    for p in sorted(packaged("correspondence").glob("*.toml")):
        cfg = tomllib.loads(p.read_text())
        if cfg.get("template"):
            out.setdefault(cfg.get("corpus", "rigged"), []).append(p.stem)
    return out


def test_split_models_dev_needs_no_shared_data(monkeypatch):
    monkeypatch.delenv("RIGJAX_SHARED", raising=False)
    split = tomllib.loads((ROOT / "configs" / "splits.toml").read_text())["dev"]
    by = _configs_by_corpus()
    hand = sorted([m for m in by["rigged"] if m in split["rigged"]] + by["rigged_more"])
    assert len(by["rigged_more"]) == 24
    assert ev.split_models("dev", templated=True) == hand
    every = ev.split_models("dev")  # the default: the template-less rigged/ models too, last
    assert every == hand + [m for m in split["rigged"] if m not in hand]
    assert {"spider", "rigged_simple"} <= set(every) and len(every) == len(hand) + 2
    assert ev.split_models("dev", rigged=False) == by["rigged_more"]
    with pytest.raises(ConfigError, match="no split"):
        ev.split_models("train")


def test_split_models_test_corpora(tmp_path):
    _write_test_corpora(tmp_path)
    split = tomllib.loads((ROOT / "configs" / "splits.toml").read_text())["test"]
    rigged = [m for m in _configs_by_corpus()["rigged"] if m in split["rigged"]]
    auto = ["ant_dog", "zed_walker", "modelsresource/7", "modelsresource/10"]
    assert ev.split_models("test", tmp_path) == rigged + auto
    assert ev.split_models("test", tmp_path, rigged=False, templated=True) == auto
    with pytest.raises(ConfigError, match="SOURCES.md"):
        ev.split_models("test", tmp_path / "elsewhere")


def test_split_ground_truth_dispatch(monkeypatch, tmp_path):
    """Each kind of split name goes to its loader with its corpus folder; the costs see its mesh."""
    _write_test_corpora(tmp_path)
    (tmp_path / "corpus" / "rigged" / "spider").mkdir(parents=True)
    calls = []
    monkeypatch.setattr(ev, "load_modelsresource_case", lambda c, f: calls.append(("case", c, f)))
    monkeypatch.setattr(ev, "load_auto_ground_truth", lambda m, f, params=None: calls.append(("auto", m, f)))
    monkeypatch.setattr(ev, "load_ground_truth", lambda m, f, params=None: calls.append(("gt", m, f)))
    c = tmp_path / "corpus"
    for name in ("modelsresource/7", "ant_dog", "rigged_test/bug", "fox", "quaternius_cat_2017", "spider"):
        ev.split_ground_truth(name, tmp_path)
    assert calls == [("case", "7", c / "modelsresource"), ("auto", "ant_dog", c / "rigged_test"),
                     ("auto", "bug", c / "rigged_test"), ("gt", "fox", c / "rigged"),
                     ("gt", "quaternius_cat_2017", c / "rigged_more"), ("gt", "spider", c / "rigged")]
    with pytest.raises(ConfigError, match="no such folder"):
        ev.split_ground_truth("nobody", tmp_path)
    assert ev._model_size("modelsresource/7", c) == len("v 0 0 0\n" * 50)
    assert ev._model_size("nobody", c) == 0


# ----------------------------------------------------------------------------- configs

# The rigged/ corpus's configs (those of rigged_more/ carry corpus = "rigged_more": tests/test_real.py).
CONFIGS = [p for p in sorted(packaged("correspondence").glob("*.toml"))
           if tomllib.loads(p.read_text()).get("corpus", "rigged") == "rigged"]
RIGGED = CORPUS / "rigged"


def test_metrics_reexported_and_shared_root(monkeypatch, tmp_path):
    for name in metrics.__all__:
        assert getattr(ev, name) is getattr(metrics, name)
    monkeypatch.delenv("RIGJAX_SHARED", raising=False)
    with pytest.raises(ConfigError, match="RIGJAX_SHARED"):
        ev.shared_root()
    assert ev.shared_root(dev_fallback=True) == ev.Path.cwd().parent / "shared"
    assert ev.shared_root(tmp_path) == tmp_path
    monkeypatch.setenv("RIGJAX_SHARED", str(tmp_path))
    assert ev.rigged_corpus() == tmp_path / "corpus" / "rigged"
    with pytest.raises(ConfigError, match="no such ground-truth model folder"):
        ev.load_ground_truth("fox")  # the corpus comes from the environment, not the package's location


def test_correspondence_configs_are_well_formed():
    assert len(CONFIGS) == 9
    for path in CONFIGS:
        cfg = tomllib.loads(path.read_text())
        assert cfg["model"] == path.stem
        assert cfg["gt_skeleton"].startswith(path.stem + "/") and cfg["gt_mesh"].endswith(".bind.obj")
        names = set(load_skeleton(cfg["template"]).names)
        assert set(cfg["joints"]) <= names and len(cfg["joints"]) >= len(names) - 2, path.name
        assert cfg["gt_select"] in ("weighted", "weighted_or_rigid")


def test_correspondence_names_exist_in_ground_truth():
    require_shared("corpus", "rigged")
    for path in CONFIGS:
        gt = ev.load_ground_truth(path.stem, RIGGED)
        assert set(gt.correspondence.values()) <= set(gt.all_names), path.stem
        assert gt.weights.shape == (len(gt.vertices), len(gt.joints))
        assert np.allclose(gt.weights.sum(1), 1.0)
        assert (gt.parents < 0).sum() == 1, path.stem  # extra roots were attached
        assert gt.L > 0 and gt.template in ("human", "quadruped")
    wolf = ev.load_ground_truth("quaternius_wolf", RIGGED)
    assert sorted(r for r, _ in wolf.attached_pieces) == ["IKBackLeg.L", "IKBackLeg.R", "IKFrontLeg.L",
                                                          "IKFrontLeg.R"]
    robot = ev.load_ground_truth("robot_expressive", RIGGED)
    assert len(robot.joints) == 36 and robot.correspondence.get("lfoot") is None
    spider = ev.load_ground_truth("spider", RIGGED)  # no map: found by pattern, no template
    assert spider.template is None and len(spider.joints) == 37


# ----------------------------------------------------------------------------- reference

REF = ("reference", "pinocchio_on_rigged")
CASES = {"cesium_man": "cesium_man", "fox": "fox", "male_base_mesh_rot": "male_base_mesh",
         "male_base_mesh_asis": "male_base_mesh"}


def _reference(case):
    d = require_shared(*REF, case)
    require_shared("corpus", "rigged", CASES[case])
    ref = json.loads((d / "rigeval.json").read_text())
    a = np.loadtxt(d / "skeleton.out")
    gt = ev.load_ground_truth(CASES[case], RIGGED)
    names = load_skeleton(gt.template).names
    return ref, gt, a[:, 1:4], a[:, 4].astype(np.int64), names, np.loadtxt(d / "attachment.out")


@pytest.mark.parametrize("case", sorted(CASES))
def test_reference_skeleton_metrics(case):
    ref, gt, pj, pp, names, PW = _reference(case)
    res = ev.evaluate_rig(pj, pp, names, PW, gt)
    assert gt.L == pytest.approx(ref["L"], rel=1e-7)
    assert (res["n_gt_joints"], res["n_gt_bones"]) == (ref["n_gt_joints"], ref["n_gt_bones"])
    assert res["cd_j2j"] == pytest.approx(ref["cd_j2j"], rel=1e-7)
    assert res["cd_j2b"] == pytest.approx(ref["cd_j2b"], rel=1e-7)
    # the reference's bone sampling is not published: ours (0.0025 L steps) is within 0.4 %
    assert res["cd_b2b"] == pytest.approx(ref["cd_b2b"], rel=5e-3)
    m = res["mapped"]
    assert m["mean"] == pytest.approx(ref["mapped"]["mean"], rel=1e-9)
    assert m["argmax"] == ref["mapped"]["argmax"] and m["n"] == ref["mapped"]["n"]
    assert m["per_joint"] == pytest.approx(ref["mapped"]["per_joint"], rel=1e-9)


@pytest.mark.parametrize("case", sorted(CASES))
def test_reference_skin_metrics_with_reference_mapping(case):
    """Given the reference's bone mapping, thresholds, sums and counts reproduce it exactly."""
    ref, gt, pj, pp, names, PW = _reference(case)
    kw = dict(gt_names=gt.names, vertices=gt.vertices, L=gt.L)
    r = ref["skin_pred2gt"]
    s = ev.skin_metrics(PW, pj, pp, gt.weights, gt.joints, gt.parents, mode="pred2gt",
                        pred_to_gt={int(b): n for b, n in r["pred_to_gt"].items()}, **kw)
    for k in ("precision", "recall", "avg_l1"):
        assert s[k] == pytest.approx(r[k], rel=1e-9), k
    assert s["n_gt_carriers"] == r["n_gt_carriers"] and s["n_valid_vertices"] == r["n_valid_vertices"]
    assert sorted(s["gt_carriers_unreached"]) == sorted(r["gt_carriers_unreached"])
    r = ref["skin_mutual"]
    g2p = {n: g["pred_bones"][0] for g in r["groups"] for n in g["gt"]}
    s = ev.skin_metrics(PW, pj, pp, gt.weights, gt.joints, gt.parents, mode="mutual",
                        pred_to_gt={int(b): n for b, n in r["pred_to_gt"].items()}, gt_to_pred=g2p, **kw)
    assert s["n_groups"] == r["n_groups"]
    for k in ("precision", "recall", "avg_l1"):
        assert s[k] == pytest.approx(r[k], rel=1e-9), k


# pred->gt assignments of our nearest-carrier rule that differ from the reference's (bone: ours)
_KNOWN_DIFF = {"cesium_man": {2}, "male_base_mesh_asis": {13}}


@pytest.mark.parametrize("case", sorted(CASES))
def test_reference_skin_metrics_own_mapping(case):
    ref, gt, pj, pp, names, PW = _reference(case)
    res = ev.evaluate_rig(pj, pp, names, PW, gt)
    s, r = res["skin"], ref["skin_pred2gt"]
    diff = {b for b, n in s["pred_to_gt"].items() if n != r["pred_to_gt"][str(b)]}
    assert diff == _KNOWN_DIFF.get(case, set())
    if not diff:
        for k in ("precision", "recall", "avg_l1"):
            assert s[k] == pytest.approx(r[k], rel=1e-9), k
    else:
        assert abs(s["precision"] - r["precision"]) < 0.1 and abs(s["recall"] - r["recall"]) < 0.05
    if case == "male_base_mesh_rot":  # every mapping agrees, both ways
        for k in ("precision", "recall", "avg_l1"):
            assert res["skin_mutual"][k] == pytest.approx(ref["skin_mutual"][k], rel=1e-9), k


def test_run_eval_dev_split_with_reference_rigs(monkeypatch, capsys):
    """The runner on the real dev split (rigged/ dev models and rigged_more/), its rigger replaced by
    the original's outputs where there are some."""
    from rigjax import pipeline

    require_shared("corpus", "rigged")
    require_shared("corpus", "rigged_more")
    refs = {m: _reference(m) for m in ("cesium_man", "fox")}
    rotations = {}

    def fake_rig(mesh, skeleton, config=None, rotate=None):
        rotations[mesh.parent.name] = np.asarray(rotate)
        for _ref, gt, pj, pp, names, PW in refs.values():
            if mesh == gt.mesh_path:
                assert skeleton == gt.template
                return SimpleNamespace(joints=pj, parents=pp, names=names, weights=PW,
                                       mesh=SimpleNamespace(input_to_mesh=np.arange(len(PW))))
        raise EmbeddingError("not in this test")

    monkeypatch.setattr(pipeline, "rig", fake_rig)
    assert ev.run_eval("dev", shared=SHARED) == 1
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()[2:]}
    more = _configs_by_corpus()["rigged_more"]
    assert set(lines) == {"cesium_man", "male_base_mesh", "fox", "quaternius_wolf", "rigged_simple",
                          "spider", *more}
    assert len(lines) == 30 and len(rotations) == 28  # the two without a template are not rigged
    for m, (ref, *_rest) in refs.items():
        assert lines[m].split()[1] == f"{ref['cd_j2j']:.2f}" and lines[m].endswith("ok")
    assert "FAILED EmbeddingError" in lines["quaternius_wolf"] and "skipped" in lines["spider"]
    assert all("FAILED EmbeddingError" in lines[m] for m in more)
    for m, corpus in (("male_base_mesh", RIGGED), ("fox", RIGGED), (more[0], CORPUS / "rigged_more")):
        gt = ev.load_ground_truth(m, corpus)  # each upright as its correspondence says
        want = np.eye(3) if gt.input_rotation is None else gt.input_rotation
        np.testing.assert_array_equal(rotations[gt.mesh_path.parent.name], want)


def test_input_rotation_axis_degrees_matches_matrix(tmp_path, monkeypatch):
    """male_base_mesh gives its rotation both ways: axis/degrees alone must give the same matrix."""
    cfg = ev.correspondence_config("male_base_mesh")["input_rotation"]
    from rigjax.geometry import axis_vector, rotation_about_axis

    R = rotation_about_axis(axis_vector(cfg["axis"]), np.radians(cfg["degrees"]))
    np.testing.assert_allclose(R, cfg["matrix"], atol=1e-12)
