"""The verdict passes a right rig of a procedural character and flags deliberately wrong ones."""

import numpy as np
import pytest
from conftest import require_shared

from rigjax.orient import rotate_points, rotated_graph, yaw
from rigjax.procedural import make_biped
from rigjax.search import discrete_embed
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize
from rigjax.template_select import rank_templates
from rigjax.verdict import rig_signals, verdict


@pytest.fixture(scope="module")
def biped():
    c = make_biped()
    m = c.to_mesh()
    return c, m, discretize(m)


def _signals(skel, joints, V, disc, emb, R=None, **kw):
    R = np.eye(3) if R is None else R
    def sd(P):  # the field is in the mesh's own frame
        return disc.field.value(rotate_points(P, R.T))

    return rig_signals(skel.names, skel.parents, joints, V, symmetric=skel.symmetric,
                       signed_distance=sd, penalty=emb.penalty, basis=emb.basis, **kw)


def test_right_rig_is_ok(biped):
    c, m, d = biped
    skel = load_skeleton("human")
    emb = discrete_embed(d.graph, reduce_skeleton(skel))
    s = _signals(skel, c.normalized_joints(m), m.vertices, d, emb, front_score=3.0, axis_gap=0.2)
    v = verdict(s)
    assert v["status"] == "ok", v


def test_arms_forced_into_the_legs_is_doubtful(biped):
    c, m, d = biped
    skel = load_skeleton("human")
    gt = dict(zip(skel.names, c.normalized_joints(m)))
    emb = discrete_embed(d.graph, reduce_skeleton(skel),
                         hints={"lhand": tuple(gt["lfoot"])}, fallback=False)  # both hands: nothing fits
    v = verdict(_signals(skel, emb.joints, m.vertices, d, emb))
    assert v["status"] == "doubtful" and v["reasons"], v


def test_mirrored_frame_is_doubtful(biped):
    c, m, d = biped
    skel = load_skeleton("human")
    # Facing -z: joints of the flipped frame, with a negative front/back vote.
    g = rotated_graph(d.graph, yaw(180))
    emb = discrete_embed(g, reduce_skeleton(skel))
    v = verdict(_signals(skel, emb.joints, rotate_points(m.vertices, yaw(180)), d, emb,
                         R=yaw(180), front_score=-2.0))
    assert v["status"] == "doubtful"
    assert any("front" in r for r in v["reasons"])


def test_a_frame_turned_off_the_mirror_plane_is_doubtful(biped):
    # Turned 90 degrees about the up axis, the human's left/right runs along the character's
    # front: the skeleton may still fit, but not across the mesh's mirror plane.
    from rigjax.orient import mirror_angle, mirror_plane

    c, m, d = biped
    skel = load_skeleton("human")
    emb = discrete_embed(d.graph, reduce_skeleton(skel))
    normal = mirror_plane(m.vertices, m.faces).normal
    right = _signals(skel, c.normalized_joints(m), m.vertices, d, emb, front_score=3.0, axis_gap=0.2,
                     mirror_angle=mirror_angle(np.eye(3), normal))
    assert verdict(right)["status"] == "ok"
    turned = {**right, "mirror_angle": mirror_angle(yaw(90.0), normal)}
    v = verdict(turned)
    assert v["status"] == "doubtful" and any("mirror plane" in r for r in v["reasons"]), v


def test_rank_templates_is_fair():
    r = rank_templates({"human": 0.02, "quadruped": 0.03})
    assert r[0]["template"] == "human"
    r = rank_templates({"human": np.inf, "quadruped": 0.3})
    assert r[0]["template"] == "quadruped"


def test_poor_fit_of_the_automatic_template_says_no_template_fits(biped):
    """skeleton auto: when even the best template fits badly (a fish, a snake), the verdict says
    so first; a template the user named gets only the symptoms, a good fit nothing."""
    c, m, d = biped
    skel = load_skeleton("human")
    red = reduce_skeleton(skel)
    gt = dict(zip(skel.names, c.normalized_joints(m)))
    # A legless-like fit: both feet forced up into the hands' spheres.
    bad = discrete_embed(d.graph, red, hints={"lfoot": tuple(gt["lhand"]), "rfoot": tuple(gt["rhand"])},
                         fallback=False)
    s = _signals(skel, bad.joints, m.vertices, d, bad, template="human", typical_penalty=0.0152)
    assert s["penalty"] > 0.25 or s["penalty_ratio"] > 5.0, s  # the forced fit is a poor one
    v = verdict(s)
    assert v["status"] == "doubtful"
    assert v["reasons"][0].startswith("no template fits this shape well (best: human, penalty "), v
    named = verdict(_signals(skel, bad.joints, m.vertices, d, bad, typical_penalty=0.0152))
    assert named["status"] == "doubtful" and not any("no template" in r for r in named["reasons"])
    good = discrete_embed(d.graph, red)
    ok = verdict(_signals(skel, c.normalized_joints(m), m.vertices, d, good, template="human",
                          typical_penalty=0.0152, front_score=3.0, axis_gap=0.2))
    assert ok["status"] == "ok", ok


def test_a_collapsed_template_loses_a_near_tie_to_one_that_spans_the_mesh():
    # The dev stegosaurus: the human collapses into a part (span 0.37) at 0.360, the quadruped
    # spans it (0.61) at 0.394.
    pens = {"human": 0.360, "quadruped": 0.394}
    assert rank_templates(pens)[0]["template"] == "human"  # no spans: the penalty alone
    r = rank_templates(pens, spans={"human": 0.37, "quadruped": 0.61})
    assert [x["template"] for x in r] == ["quadruped", "human"] and r[0]["span"] == 0.61
    # not a near tie (a human with big accessories: 0.108 vs 0.6): the penalty decides
    assert rank_templates({"human": 0.108, "quadruped": 0.6},
                          spans={"human": 0.43, "quadruped": 0.7})[0]["template"] == "human"
    # both collapsed, or the best spans the mesh: the penalty decides
    assert rank_templates(pens, spans={"human": 0.37, "quadruped": 0.45})[0]["template"] == "human"
    assert rank_templates(pens, spans={"human": 0.8, "quadruped": 0.9})[0]["template"] == "human"


def test_a_variant_ranks_first_only_when_it_beats_its_base_clearly():
    # The horse varies the quadruped: a lead within [template] variant_margin is frame noise.
    from rigjax.params import default_options

    m = default_options().template.variant_margin
    assert 0 < m < 1
    close = {"human": 0.1, "quadruped": 0.0193, "horse": 0.0193 * (1 - m / 2)}
    assert [r["template"] for r in rank_templates(close)] == ["quadruped", "horse", "human"]
    clear = {"human": 0.1, "quadruped": 0.0193, "horse": 0.0193 * (1 - 2 * m)}
    assert rank_templates(clear)[0]["template"] == "horse"
    # the span rule brings a near-tied variant first over a collapsed human; its base, as near,
    # takes its place
    pens = {"human": 0.3595, "horse": 0.3797, "quadruped": 0.3941}
    spans = {"human": 0.37, "horse": 0.66, "quadruped": 0.61}
    assert [r["template"] for r in rank_templates(pens, spans=spans)][0] == "quadruped"
    # ... but not a base that collapsed where the variant spans
    assert rank_templates(pens, spans={**spans, "quadruped": 0.3})[0]["template"] == "horse"


def test_auto_template_picks_the_quadruped_for_the_dev_stegosaurus():
    require_shared("corpus", "rigged_more")
    from rigjax.evaluate import shared_root
    from rigjax.learn.data import dev_ground_truth
    from rigjax.pipeline import rig

    gt = dev_ground_truth("quaternius_stegosaurus", shared_root(None, dev_fallback=True))
    r = rig(gt.mesh_path, "auto", rotate=gt.input_rotation if gt.input_rotation is not None else np.eye(3))
    assert r.skeleton.name in ("quadruped", "horse")
    ranks = {x["template"]: x for x in r.report["templates"]}
    assert ranks["human"]["score"] < ranks[r.skeleton.name]["score"]  # won on the span, not the penalty
    assert r.report["verdict"]["status"] == "doubtful"  # still a near tie: the verdict says so


def test_foot_lift_is_the_highest_foot_over_the_height():
    from rigjax.geometry import foot_lift

    V = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.0], [0.0, 4.0, 1.0]])  # height 4, floor at 0
    J = np.array([[0.0, 3.0, 0.0], [0.0, 0.2, 0.0], [0.0, 1.0, 0.0]])
    assert foot_lift(J, (False, True, True), V) == pytest.approx(0.25)  # the highest foot, 1 / 4
    assert foot_lift(J, (False, True, False), V) == pytest.approx(0.05)
    assert foot_lift(J, (False, False, False), V) is None
    # measured from each foot's surface (a joint 0.2 inside its foot touches the ground) ...
    assert foot_lift(J, (False, True, False), V, clearance=[0.0, 0.2, 0.0]) == pytest.approx(0.0)
    assert foot_lift(J, (False, True, True), V, clearance=[0.0, 0.2, 0.4]) == pytest.approx(0.15)
    # ... never below the ground
    assert foot_lift(J, (False, True, False), V, clearance=[0.0, 0.5, 0.0]) == 0.0


def test_a_template_off_the_ground_loses_to_one_standing_on_it():
    # The dev stegosaurus in a random frame: the human stands it on its tail (0.299, its highest
    # foot at 20% of the height), the quadruped stands on its feet (0.392).
    from rigjax.params import default_options
    from rigjax.template_select import relevant_below

    p = default_options().template
    pens = {"human": 0.299, "quadruped": 0.392}
    lifts = {"human": 0.196, "quadruped": 0.038}
    assert rank_templates(pens)[0]["template"] == "human"  # the penalty alone
    r = rank_templates(pens, lifts=lifts)
    assert [x["template"] for x in r] == ["quadruped", "human"] and r[1]["foot_lift"] == 0.196
    # a preference, not a rule: off the ground but fitting far better, it stays first
    far = {"human": 0.9 * p.ground_overrule * 0.392, "quadruped": 0.392}
    assert rank_templates(far, lifts=lifts)[0]["template"] == "human"
    # both off the ground, or no feet to judge (None): the penalty decides
    assert rank_templates(pens, lifts={"human": 0.196, "quadruped": 0.3})[0]["template"] == "human"
    assert rank_templates(pens, lifts={"human": None, "quadruped": 0.038})[0]["template"] == "human"
    # ... and the span rule does not bring the lifted template back
    r = rank_templates(pens, spans={"human": 0.8, "quadruped": 0.4}, lifts=lifts)
    assert r[0]["template"] == "quadruped"
    # with only the lifted human embedded, a later template's frames matter up to its score over
    # ground_overrule (the quadruped's 0.422 in the other random frame lies beyond the margins of
    # a grounded 0.299) ...
    human = {"human": 0.299}
    assert relevant_below([0.299]) < 0.422 < 0.299 / p.ground_overrule <= relevant_below(human, lifts=lifts)
    assert relevant_below(human) == relevant_below([0.299])
    # ... and once a template on the ground is embedded, up to its margins
    assert relevant_below(pens, lifts=lifts) == relevant_below({"quadruped": 0.392})


def test_auto_template_does_not_stand_the_dev_stegosaurus_on_its_tail():
    """Turned to one of bench_trust_e2e's random frames (seed 3), the human fitted the stegosaurus
    stood on its tail better than the quadruped fitted it on its feet (0.299 vs 0.392)."""
    require_shared("corpus", "rigged_more")
    from rigjax.evaluate import shared_root
    from rigjax.learn.data import dev_ground_truth
    from rigjax.mesh import load_mesh
    from rigjax.orient import yaw
    from rigjax.pipeline import rig

    gt = dev_ground_truth("quaternius_stegosaurus", shared_root(None, dev_fallback=True))
    m = load_mesh(gt.mesh_path)
    up = m.input_vertices @ (np.eye(3) if gt.input_rotation is None else gt.input_rotation).T
    M = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ yaw(-7.2)
    r = rig((up @ M.T, m.faces), "auto", refine=False)
    assert r.skeleton.name in ("quadruped", "horse")
    ranks = {x["template"]: x for x in r.report["templates"]}
    assert ranks["human"]["penalty"] < ranks[r.skeleton.name]["penalty"]  # won on the ground
    assert ranks["human"]["foot_lift"] > 0.12 > ranks[r.skeleton.name]["foot_lift"]
    assert r.report["verdict"]["status"] == "doubtful"  # a poor fit of every template
