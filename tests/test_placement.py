"""Learned joint placement: the basis on tiny exact cases, the fit against a known answer, gradients
against finite differences, the tables, and the pipeline step."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_shared

from rigjax._config import packaged
from rigjax.errors import ConfigError
from rigjax.field import SignedDistance
from rigjax.learn.placement import build_cases, placement_settings, validate
from rigjax.learn.run import load_config, run_learn
from rigjax.metrics import cd_j2j
from rigjax.params import default_options, load_options
from rigjax.pipeline import rig
from rigjax.placement import (
    BASIS_NAMES,
    PlacementExample,
    fit_placement,
    load_placement,
    place_joints,
    placement_basis,
    placement_loss,
    placement_table,
    side_signs,
)
from rigjax.procedural import make_biped
from rigjax.skeleton import load_skeleton

K = len(BASIS_NAMES)


def _chain():
    # root at the origin, a midline child up, a left (-x) child with a grandchild further left
    P = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [-1.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    return P, [-1, 0, 0, 2], np.array([0.0, 0.0, -1.0, -1.0])


def test_basis_on_a_tiny_exact_case():
    P, par, side = _chain()
    depth = np.array([0.5, 0.25, 0.1, 0.2])
    B = np.asarray(placement_basis(P, par, depth, np.eye(3), side))
    assert B.shape == (4, 3, K)
    np.testing.assert_allclose(B[0, :, 0], 0.0)  # the root has no incoming bone
    np.testing.assert_allclose(B[3, :, 0], [-2.0, 0.0, 0.0])
    np.testing.assert_allclose(B[0, :, 1], [-0.5, 1.0, 0.0])  # mean of the two children
    np.testing.assert_allclose(B[3, :, 1], 0.0)  # a leaf
    np.testing.assert_allclose(B[1, :, 2], [0.0, 0.25, 0.0])  # depth * up
    np.testing.assert_allclose(B[2, :, 3], [0.0, 0.0, 0.1])  # depth * forward
    np.testing.assert_allclose(B[2, :, 4], [-0.1, 0.0, 0.0])  # outward of a -x joint is -x
    np.testing.assert_allclose(B[1, :, 4], 0.0)  # midline joints have no outward direction


def test_the_basis_turns_with_the_character():
    P, par, side = _chain()
    depth = np.array([0.5, 0.25, 0.1, 0.2])
    C = np.random.default_rng(0).normal(size=(4, K))
    R = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    a = np.asarray(place_joints(P, par, depth, np.eye(3), side, C))
    # the character turned by R (x -> R x): its template axes become R e_i, the rows of R^T
    b = np.asarray(place_joints(P @ R.T, par, depth, R.T, side, C))
    np.testing.assert_allclose(b, a @ R.T, atol=1e-12)


def _examples(skel, truth, n, rng, drop=True):
    side = side_signs(skel)
    out = []
    for _ in range(n):
        P = skel.scaled_positions + rng.normal(scale=0.02, size=(skel.n_joints, 3))
        depth = rng.uniform(0.01, 0.05, skel.n_joints)
        B = np.asarray(placement_basis(P, skel.parents, depth, np.eye(3), side))
        placed = P + np.einsum("jck,jk->jc", B, truth)
        artist = placed.copy()
        if drop:
            artist[rng.integers(skel.n_joints)] = np.nan  # an unmapped joint: no target, not a zero one
        extra = placed[:4]  # the artist has more joints (here helper joints on top of others)
        size = float(rng.uniform(0.5, 2))
        out.append(PlacementExample(P, B, artist, np.concatenate([placed, extra]), size=size))
    return out


def test_fit_recovers_known_coefficients_and_mirrors_share_them():
    skel = load_skeleton("human")
    rng = np.random.default_rng(2)
    truth = rng.normal(scale=0.3, size=(skel.n_joints, K))
    sym = np.asarray(skel.symmetric)
    truth[sym >= 0] = truth[sym[sym >= 0]]  # mirrors share a row
    examples = _examples(skel, truth, 12, rng)
    absent = np.all(examples[0].basis == 0, axis=1)  # (J, K): no incoming bone at the root, ...
    assert absent.sum() == 1 + 5 + 4  # the root; the five leaves; the four midline joints' outward
    truth[absent] = 0.0
    C, rep = fit_placement(examples, skel.symmetric, ridge=1e-9, mapped_weight=1.0)
    assert rep["loss_after"] < 1e-3 * rep["loss_before"]
    np.testing.assert_allclose(C, truth, atol=2e-3)
    np.testing.assert_allclose(C[sym >= 0], C[sym[sym >= 0]], atol=0)
    shrunk, _ = fit_placement(examples, skel.symmetric, ridge=10.0, mapped_weight=1.0)
    assert np.abs(shrunk).sum() < 0.5 * np.abs(truth).sum()  # the ridge pulls towards "leave it"


def test_the_loss_is_cd_j2j_plus_the_mapped_distance():
    skel = load_skeleton("human")
    rng = np.random.default_rng(5)
    ex = _examples(skel, np.zeros((skel.n_joints, K)), 1, rng, drop=False)[0]
    C = rng.normal(scale=0.2, size=(skel.n_joints, K))
    X = ex.joints + np.einsum("jck,jk->jc", ex.basis, C)
    artist_joints = ex.artist_joints + rng.normal(scale=0.05, size=ex.artist_joints.shape)
    mapped = 100 * np.linalg.norm(X - ex.artist, axis=1).mean() / ex.size
    pad = np.concatenate([artist_joints, np.full((3, 3), 1e3)])  # padding must not count
    mask = np.arange(len(pad)) < len(artist_joints)
    got = placement_loss(jnp.asarray(C), ex.joints, ex.basis, ex.artist, np.ones(skel.n_joints, bool), pad,
                         mask, ex.size, 0.7)
    want = cd_j2j(X, artist_joints, ex.size) + 0.7 * mapped
    assert abs(float(got) - want) < 1e-6 * want


def test_gradients_match_finite_differences():
    P, par, side = _chain()
    depth = jnp.array([0.5, 0.25, 0.1, 0.2])
    C = jnp.asarray(np.random.default_rng(3).normal(size=(4, K)))
    target = jnp.ones((4, 3))

    def loss(joints, coef):
        return jnp.sum((place_joints(joints, par, depth, jnp.eye(3), side, coef) - target) ** 2)

    gj, gc = jax.grad(loss, argnums=(0, 1))(jnp.asarray(P), C)
    h = 1e-6
    for (i, k), g in (((1, 0), gc), ((3, 4), gc)):
        e = jnp.zeros_like(C).at[i, k].set(h)
        fd = (loss(P, C + e) - loss(P, C - e)) / (2 * h)
        assert abs(float(g[i, k]) - float(fd)) < 1e-6 * max(1.0, abs(float(fd)))
    e = jnp.zeros((4, 3)).at[2, 1].set(h)
    fd = (loss(P + e, C) - loss(P - e, C)) / (2 * h)
    assert abs(float(gj[2, 1]) - float(fd)) < 1e-6 * max(1.0, abs(float(fd)))


def test_tables_round_trip_and_bad_tables_name_the_file(tmp_path):
    skel = load_skeleton("human")
    C = np.random.default_rng(4).normal(size=(skel.n_joints, K))
    path = tmp_path / "mine.toml"
    path.write_text(placement_table(skel, C, "a note"))
    np.testing.assert_allclose(load_placement(skel, path), C, atol=1e-5)
    bad = tmp_path / "bad.toml"
    bad.write_text(placement_table(skel, C).replace("[joints]", "[joints]\ntail = [0, 0, 0, 0, 0]"))
    with pytest.raises(ConfigError, match="bad.toml.*tail"):
        load_placement(skel, bad)
    short = tmp_path / "short.toml"
    short.write_text(placement_table(skel, C).replace("head = [", "head = [1, "))
    with pytest.raises(ConfigError, match="short.toml.*head"):
        load_placement(skel, short)


def test_the_pipeline_places_joints_and_keeps_them_inside(tmp_path):
    biped = make_biped(seed=0)
    skel = load_skeleton("human")
    C = np.zeros((skel.n_joints, K))
    C[skel.index("head"), 0] = -0.4  # the head down towards the shoulders
    C[skel.index("lhand"), 4] = 50.0  # far outside the arm: must be pulled back in
    C[skel.index("lelbow"), 1] = 0.2  # an inner joint towards the hand
    path = tmp_path / "human.toml"
    path.write_text(placement_table(skel, C))
    opts = default_options()
    off = rig((biped.vertices, biped.faces), "human", up="+y", forward="+z",
              config=opts.replace(placement=dataclasses.replace(opts.placement, enabled=False)))
    on = rig((biped.vertices, biped.faces), "human", up="+y", forward="+z",
             config=opts.replace(placement=dataclasses.replace(
                 opts.placement, enabled=True, tables={"human": str(path)})))
    assert not off.report["placement"]["applied"] and on.report["placement"]["applied"]
    h, s = skel.index("head"), skel.index("shoulders")
    np.testing.assert_allclose(on.joints[h], off.joints[h] - 0.4 * (off.joints[h] - off.joints[s]), atol=1e-9)
    moved = np.linalg.norm(on.joints - off.joints, axis=1)
    e = skel.index("lelbow")
    hand = off.joints[skel.index("lhand")]
    np.testing.assert_allclose(on.joints[e], off.joints[e] + 0.2 * (hand - off.joints[e]), atol=1e-9)
    untouched = [j for j in range(skel.n_joints) if j not in (h, e, skel.index("lhand"))]
    np.testing.assert_allclose(moved[untouched], 0.0, atol=1e-12)
    np.testing.assert_allclose(on.weights, off.weights, atol=1e-12)  # bone heat runs on the refined bones
    np.testing.assert_allclose(on.report["placement"]["refined_joints"], off.joints, atol=1e-9)
    assert on.report["placement"]["pulled_inside"] >= 1
    assert np.all(np.asarray(on.report["placement"]["depth"]) >= 0)
    d = SignedDistance(biped.vertices, biped.faces)(on.joints[[skel.index("lhand")]])
    assert d[0] < 0  # the hand stayed inside the arm
    inner = rig((biped.vertices, biped.faces), "human", up="+y", forward="+z",
                config=opts.replace(placement=dataclasses.replace(
                    opts.placement, enabled=True, leaves=False, tables={"human": str(path)})))
    np.testing.assert_allclose(inner.joints[[h, skel.index("lhand")]], off.joints[[h, skel.index("lhand")]],
                               atol=1e-12)  # leaves stay where refinement put them
    np.testing.assert_allclose(inner.joints[e], on.joints[e], atol=1e-12)


# ------------------------------------------------------------------ learning from the dev artist rigs


def test_learning_refuses_test_models_before_rigging_anything():
    with pytest.raises(ConfigError, match="not dev|never learn|test"):
        build_cases(["quaternius_men_farmer", "kaykit_mage"])


def test_learned_placement_moves_dev_rigs_towards_the_artists(tmp_path):
    require_shared("corpus", "rigged_more")
    cfg = load_config(packaged("learn", "placement.toml"), "small")
    out = tmp_path / "tables"
    cache = {"data": {"cache": str(tmp_path / "cache")}}
    learned = run_learn("placement", packaged("learn", "placement.toml"), out, variant="small",
                        progress=False, overrides=cache)
    assert set(learned) == {"human"}
    skel = load_skeleton("human")
    np.testing.assert_allclose(load_placement(skel, out / "human.toml"), learned["human"], atol=1e-5)
    cases = build_cases(cfg["data"]["models"], cache=tmp_path / "cache", progress=False)  # from the cache
    assert len(cases) == 3 and all(c.right for c in cases)
    settings = placement_settings(cfg)
    before = [c.scores(c.example.joints, settings.tolerance)["cd"] for c in cases]
    after = [c.scores(c.placed(learned["human"]), settings.tolerance)["cd"] for c in cases]
    assert np.mean(after) < 0.97 * np.mean(before)  # in-sample: closer to the artists' joints
    rows = validate(cases, settings, {"human": "model"})  # held out: each placed by the other two
    assert [r["n_train"] for r in rows] == [2, 2, 2]
    assert all(np.isfinite(r["after"]["cd"]) for r in rows)


def test_the_default_places_joints_and_pinocchio2007_does_not():
    assert default_options().placement.enabled
    old = load_options("pinocchio2007")
    assert not old.placement.enabled and old.weights == default_options().weights
    for name in ("human", "quadruped"):  # the packaged tables match their templates
        skel = load_skeleton(name)
        C = load_placement(skel)
        assert C is not None and C.shape == (skel.n_joints, K) and np.abs(C).max() > 0


def test_a_template_of_ones_own_named_like_a_built_in_one_gets_no_packaged_table():
    human = load_skeleton("human")
    mine = dataclasses.replace(human, names=tuple(n.upper() for n in human.names))
    assert load_placement(mine) is None
    assert load_placement(dataclasses.replace(human, name="my_biped")) is None
