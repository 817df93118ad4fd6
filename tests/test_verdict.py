"""The verdict passes a right rig of a procedural character and flags deliberately wrong ones."""

import numpy as np
import pytest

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
