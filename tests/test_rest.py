"""Learned rest pose of the template (rigjax.learn.proportions): the mirrored offsets on exact cases, the
Jacobian through the refinement's implicit adjoint against finite differences, the Gauss-Newton fit on
a linear problem with a known answer, the tables, and the pipeline step."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_shared
from test_refine import SMOOTH, Y_SKELETON, _blob_problem

from rigjax._config import packaged
from rigjax.errors import ConfigError
from rigjax.learn.proportions import (
    RestCase,
    RestSettings,
    build_rest_cases,
    case_loss,
    fit_offsets,
    linearise,
    offsets_matrix,
    refined,
    rest_positions,
)
from rigjax.learn.run import load_config, run_learn
from rigjax.metrics import cd_j2j
from rigjax.params import default_options
from rigjax.pipeline import rig
from rigjax.placement import load_placement, load_rest, placement_table
from rigjax.procedural import make_biped
from rigjax.skeleton import load_skeleton


def test_offsets_mirror_and_keep_the_root():
    skel = load_skeleton("human")
    M = offsets_matrix(skel)
    owners = {j if s < 0 else s for j, s in enumerate(skel.symmetric)}
    assert M.shape == (3 * skel.n_joints, 3 * (len(owners) - 1))  # the root has no offset
    theta = np.random.default_rng(0).normal(size=M.shape[1])
    D = np.asarray(rest_positions(skel, theta)) - skel.positions
    assert np.all(D[0] == 0)
    for j, s in enumerate(skel.symmetric):
        if s >= 0:  # a mirror moves as its pair, x mirrored
            np.testing.assert_allclose(D[j], D[s] * np.array([-1.0, 1.0, 1.0]), atol=0)
    assert np.all(np.abs(D[1:]).sum(axis=1) > 0)  # every other joint has its own offset


def _blob_case():
    field, j0, medial = _blob_problem()
    A = np.diag([2.0, 2.0, 2.0]) @ np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return RestCase("blob", Y_SKELETON, np.asarray(j0), field, jnp.asarray(medial), A,
                    np.array([1.0, -2.0, 0.5]), np.eye(3), 0.5, np.zeros((2, 3)), 1.0)


def test_the_jacobian_through_the_refinement_matches_central_differences():
    case = _blob_case()
    opts = dataclasses.replace(default_options(), refine=SMOOTH)
    P = offsets_matrix(case.skeleton).shape[1]
    theta = np.zeros(P)
    X, Jac = linearise(case, theta, opts)
    np.testing.assert_allclose(X, case.to_artist(refined(case, theta, opts)), atol=1e-12)
    assert Jac.shape == (4, 3, P) and np.abs(Jac).max() > 1e-3
    eps = 1e-4  # as test_refine: the solves resolve the joints to ~1e-8
    for p in range(P):
        e = np.zeros(P)
        e[p] = eps
        fd = (case.to_artist(refined(case, theta + e, opts)) - case.to_artist(refined(case, theta - e, opts)))
        np.testing.assert_allclose(Jac[..., p], fd / (2 * eps), rtol=2e-3, atol=2e-3 * np.abs(Jac).max())


def test_a_gauss_newton_step_solves_a_linear_problem_with_a_known_answer():
    """Refined joints that are exactly linear in the offsets, the artists' joints at a known offset:
    with no ridge and a wide trust box one step lands on it (CD-J2J ~ 0)."""
    skel = load_skeleton("human")
    P = offsets_matrix(skel).shape[1]
    rng = np.random.default_rng(3)
    truth = 0.02 * rng.normal(size=P)
    lins = []
    for i in range(4):
        X0 = rng.normal(size=(skel.n_joints, 3))
        Jac = rng.normal(size=(skel.n_joints, 3, P))
        case = RestCase(f"c{i}", skel, X0, None, None, np.eye(3), np.zeros(3), np.eye(3), 1.0,
                        X0 + Jac @ truth, 2.0)
        lins.append((case, X0, Jac))
    before = np.mean([case_loss(c, x) for c, x, _ in lins])
    theta = fit_offsets(lins, np.zeros(P), RestSettings(ridge=0.0, trust=1.0, max_steps=2000))
    after = [cd_j2j(x + j @ theta, c.artist_joints, c.size) for c, x, j in lins]
    assert before > 10 and max(after) < 0.05 * before
    np.testing.assert_allclose(theta, truth, atol=2e-3)
    # The trust box holds: no component moves further than trust * the template's height.
    height = float(np.ptp(np.asarray(skel.positions)[:, 1]))
    small = fit_offsets(lins, np.zeros(P), RestSettings(ridge=0.0, trust=0.001))
    assert np.abs(small).max() <= 0.001 * height + 1e-12


def test_rest_tables_round_trip_and_bad_ones_name_the_file(tmp_path):
    skel = load_skeleton("human")
    C = np.random.default_rng(1).normal(size=(skel.n_joints, 5))
    D = np.random.default_rng(2).normal(scale=0.01, size=(skel.n_joints, 3))
    path = tmp_path / "human.toml"
    path.write_text(placement_table(skel, C, "a test", rest=D))
    np.testing.assert_allclose(load_rest(skel, path), D, atol=1e-5)
    np.testing.assert_allclose(load_placement(skel, path), C, atol=1e-5)
    path.write_text(placement_table(skel, C, "no rest"))
    assert load_rest(skel, path) is None
    bad = path.read_text() + "\n[rest]\nhead = [0.1, 0.2]\n"
    path.write_text(bad)
    with pytest.raises(ConfigError, match=r"human\.toml.*\[rest\] head"):
        load_rest(skel, path)


def test_the_pipeline_refines_against_the_learned_rest_pose(tmp_path):
    biped = make_biped(seed=2)
    skel = load_skeleton("human")
    C = np.zeros((skel.n_joints, 5))
    opts = default_options()
    args = dict(up="+y", forward="+z")

    def with_rest(D, on=True):
        path = tmp_path / f"t{abs(hash(D.tobytes()))}.toml"
        path.write_text(placement_table(skel, C, rest=D))
        return dataclasses.replace(opts, placement=dataclasses.replace(
            opts.placement, enabled=False, rest_pose=on, tables={"human": str(path)}))

    zero = np.zeros((skel.n_joints, 3))
    base = rig((biped.vertices, biped.faces), "human", config=with_rest(zero, on=False), **args)
    same = rig((biped.vertices, biped.faces), "human", config=with_rest(zero), **args)
    np.testing.assert_allclose(same.joints, base.joints, atol=1e-12)
    D = zero.copy()
    D[skel.index("back")] = [0.0, 0.15, 0.0]  # the template's back joint higher up
    moved = rig((biped.vertices, biped.faces), "human", config=with_rest(D), **args)
    assert np.array_equal(moved.report["discrete"]["sites"], base.report["discrete"]["sites"])
    b = skel.index("back")
    assert moved.joints[b, 1] > base.joints[b, 1] + 1e-3 * np.ptp(biped.vertices[:, 1])
    ignored = rig((biped.vertices, biped.faces), "human", config=with_rest(D, on=False), **args)
    np.testing.assert_allclose(ignored.joints, base.joints, atol=1e-12)


def test_learning_the_rest_pose_refuses_test_models_before_anything_runs():
    with pytest.raises(ConfigError, match="not dev|never learn|test"):
        build_rest_cases(["quaternius_men_farmer", "kaykit_mage"], progress=False)


def test_learn_placement_with_the_rest_pose_writes_both_and_the_pipeline_reads_them(tmp_path):
    """``rigjax learn placement`` with ``[rest] learn = true`` on three dev artist rigs: the rest pose is
    learned through the refinement, the placement is learned on rigs refined against it, both land in
    one table, and the training rigs refined against it are closer to their artists' joints."""
    require_shared("corpus", "rigged_more")
    cfg = packaged("learn", "placement.toml")
    out = tmp_path / "tables"
    over = {"data": {"cache": str(tmp_path / "cache")}, "rest": {"learn": True, "iterations": 1}}
    learned = run_learn("placement", cfg, out, variant="small", progress=False, overrides=over)
    skel = load_skeleton("human")
    D = load_rest(skel, out / "human.toml")
    assert D is not None and np.abs(D).max() > 1e-4 and np.all(D[0] == 0)
    np.testing.assert_allclose(load_placement(skel, out / "human.toml"), learned["human"], atol=1e-5)
    models = load_config(cfg, "small")["data"]["models"]
    cases = build_rest_cases(models, progress=False)
    P = offsets_matrix(skel).shape[1]
    theta = np.linalg.lstsq(offsets_matrix(skel), D.reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(np.asarray(rest_positions(skel, theta)) - skel.positions, D, atol=1e-5)
    before = np.mean([case_loss(c, c.to_artist(refined(c, np.zeros(P)))) for c in cases])
    after = np.mean([case_loss(c, c.to_artist(refined(c, theta))) for c in cases])
    assert after < before  # in-sample: the learned rest pose refines closer to the artists
