"""Weight learning: the structured hinge (vs brute force and finite differences), max-margin on procedural
characters, the refinement-weight gradient (vs central differences), the CLI core's weights TOML."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_shared

from rigjax import learn
from rigjax._config import packaged, read_toml, splits
from rigjax.errors import ConfigError
from rigjax.graph import graph_from_edges
from rigjax.learn import data as learn_data
from rigjax.learn import discrete as learn_discrete_mod
from rigjax.learn import refine_weights
from rigjax.params import default_options, load_options
from rigjax.search import best_embeddings, score_embedding

DISCRETE = packaged("learn", "discrete.toml")
ARTIST = packaged("learn", "artist.toml")
REFINE = packaged("learn", "refine.toml")
VAR = 0.15  # the configs' [data] variation: the examples are shared with run_learn's (module cache)
PAPER = default_options().weights


def random_pool(rng, N=3, K=5):
    phi_good = rng.uniform(0, 1, (N, 9))
    phi = rng.uniform(0, 1.5, (N, K, 9))
    delta = rng.uniform(0.01, 0.1, (N, K))
    mask = rng.uniform(size=(N, K)) < 0.8
    mask[:, 0] = True
    weight = rng.uniform(0.5, 2.0, N)
    return learn.Pool(*(jnp.asarray(x) for x in (phi_good, phi, delta, mask, weight)))


def brute_loss(w, pool, hyper):
    pg, ph, de, mk, wt = (np.asarray(x) for x in pool)
    xis = []
    for n in range(len(pg)):
        best = 0.0
        for k in range(ph.shape[1]):
            if mk[n, k]:
                best = max(best, de[n, k] - sum(w[d] * (ph[n, k, d] - pg[n, d]) for d in range(9)))
        xis.append(min(best, hyper.slack_cap))
    over = [max(0.0, float(pg[n] @ w) - hyper.budget_target) for n in range(len(pg))]
    hinge = sum(a * b for a, b in zip(wt, xis)) / wt.sum()
    budget = sum(a * b for a, b in zip(wt, over)) / wt.sum()
    return hyper.lam * float(w @ w) + hinge + hyper.budget_weight * budget


@pytest.mark.parametrize("cap", [math.inf, 0.15])
def test_margin_loss_bruteforce_and_gradient(cap):
    rng = np.random.default_rng(0)
    pool = random_pool(rng)
    hyper = learn.Hyper(0.01, 0.8, 1.0, cap)
    f = jax.jit(lambda w: learn.margin_loss(w, pool, hyper)[0])
    g = jax.jit(jax.grad(f))
    for _ in range(5):
        w = rng.uniform(0, 0.1, 9)
        assert float(f(jnp.asarray(w))) == pytest.approx(brute_loss(w, pool, hyper), rel=1e-12, abs=1e-14)
        eps = 1e-6  # piecewise linear + quadratic: exact away from kinks
        fd = [
            (brute_loss(w + eps * e, pool, hyper) - brute_loss(w - eps * e, pool, hyper)) / (2 * eps)
            for e in np.eye(9)
        ]
        np.testing.assert_allclose(np.asarray(g(jnp.asarray(w))), fd, rtol=1e-6, atol=1e-8)


def test_margin_loss_masks_and_separable_pool():
    rng = np.random.default_rng(1)
    pool = random_pool(rng)
    hyper = learn.Hyper(0.0, 100.0, 1.0)
    # a masked competitor changes nothing, however violated
    mask = np.asarray(pool.mask).copy()
    k = int(np.flatnonzero(~mask[0])[0]) if (~mask[0]).any() else None
    if k is not None:
        delta = np.asarray(pool.delta).copy()
        delta[0, k] = 1e6
        p2 = pool._replace(delta=jnp.asarray(delta))
        w = jnp.full(9, 0.05)
        assert float(learn.margin_loss(w, p2, hyper)[0]) == float(learn.margin_loss(w, pool, hyper)[0])
    # competitors worse in every feature: large enough weights separate them, the fit finds them
    pg = np.zeros((2, 9))
    ph = np.full((2, 3, 9), 0.5)
    sep = learn.Pool(
        jnp.asarray(pg), jnp.asarray(ph), jnp.full((2, 3), 0.1), jnp.ones((2, 3), bool), jnp.ones(2)
    )
    w0 = jnp.zeros(9)
    l0 = float(learn.margin_loss(w0, sep, hyper)[0])
    w, losses = learn.fit_weights(w0, sep, hyper, 0.01, 200, "adam")
    assert l0 == pytest.approx(0.1)
    assert float(learn.margin_loss(w, sep, hyper)[0]) < 1e-6
    assert np.all(np.asarray(w) >= 0)


def test_fit_weights_projected_and_not_worse():
    rng = np.random.default_rng(2)
    pool = random_pool(rng, N=4, K=6)
    hyper = learn.Hyper(0.01, 0.8, 1.0)
    w0 = jnp.asarray(rng.uniform(0, 0.05, 9))
    w, losses = learn.fit_weights(w0, pool, hyper, 0.003, 100, "adam")
    assert losses.shape == (100,)
    assert np.all(np.asarray(w) >= 0)
    assert float(learn.margin_loss(w, pool, hyper)[0]) <= float(learn.margin_loss(w0, pool, hyper)[0])


def test_structured_loss_hand_cases():
    class G:
        centres = np.array([[0.0, 0, 0], [0.02, 0, 0], [0.1, 0, 0], [0.0, 0.2, 0]])

    good = np.array([0, 3])
    assert learn.structured_loss(G, good, good, 0.05) == 0.0
    assert learn.structured_loss(G, good, [1, 3], 0.05) == 0.0  # 0.02 < tau: counts as correct
    assert learn.structured_loss(G, good, [2, 3], 0.05) == 0.5
    assert learn.structured_loss(G, good, [2, 3], 0.05, kind="max") == 1.0
    assert learn.structured_loss(G, good, [1, 3], 0.05, shape="ramp") == pytest.approx(0.2)
    with pytest.raises(ConfigError):
        learn.structured_loss(G, good, good, 0.05, kind="median")


def test_dev_only_and_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="never learn on test"):
        learn.reference_example("Model9")
    with pytest.raises(ConfigError, match="never learn on test"):
        learn.rigged_example("rigged_figure")
    with pytest.raises(ConfigError, match="unknown data source"):
        learn.build_examples({"sources": ["web"]})
    with pytest.raises(ConfigError, match="no variant"):
        learn.load_config(DISCRETE, variant="huge")
    with pytest.raises(ConfigError, match="what must be"):
        learn.run_learn("skin", DISCRETE)
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[data]\nsources = ["procedural"]\nbiped_seeds = [1]\nvariation = 0.15\n[learn]\nmargin = "x"\n'
    )
    with pytest.raises(ConfigError, match="margin must be float"):
        learn.run_learn("discrete", bad, tmp_path / "o.toml", progress=False)
    with pytest.raises(ConfigError, match="unknown key 'iteratons'"):
        learn.discrete_settings(learn.load_config(DISCRETE, overrides={"learn": {"iteratons": 3}}))
    with pytest.raises(ConfigError, match="select must be"):
        learn.refine_settings(learn.load_config(REFINE, overrides={"learn": {"select": "median"}}))
    with pytest.raises(ConfigError, match="refine_params"):
        learn.refine_params({"refine_params": {"max_round": 1}})


def test_cli_learn_error_is_one_line(tmp_path, capsys):
    from rigjax.cli import main

    assert main(["learn", "discrete", "--config", str(tmp_path / "nope.toml")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rigjax learn: error:") and "no such configuration file" in err and "\n" not in err


def test_learn_discrete_procedural_beats_uniform():
    """Three procedural bipeds: the loss on the working sets decreases and the learned weights
    embed at least as many correctly as the uniform start (which fails two of them)."""
    exs = [learn.procedural_example("biped", s, VAR) for s in (1, 2, 3)]
    cfg = learn.load_config(DISCRETE, overrides={"learn": {"iterations": 4, "inner_steps": 100}})
    w0 = learn.initial_weights(cfg, "discrete")
    res = learn.learn_discrete(exs, learn.discrete_settings(cfg), weights0=w0)
    assert res.weights.shape == (9,) and np.all(res.weights >= 0)
    assert np.all(res.initial == res.initial[0])
    assert len(res.curve) == 5
    assert all(r["loss_fit"] <= r["loss"] + 1e-12 for r in res.curve[:-1])
    assert res.extra["loss_final"] < res.extra["loss_initial"]
    tau = cfg["learn"]["tau"]
    uni = learn.evaluate_discrete(exs, res.initial, tau)
    new = learn.evaluate_discrete(exs, res.weights, tau)
    assert uni["n_correct"] < len(exs)  # the uniform weights fail somewhere (else the test shows nothing)
    assert new["n_correct"] > uni["n_correct"]


def test_run_learn_discrete_writes_weights_toml(tmp_path, capsys):
    out = tmp_path / "w.toml"
    res = learn.run_learn("discrete", DISCRETE, out, variant="small", progress=False)
    w = load_options(out).weights
    np.testing.assert_allclose(w.discrete, res.weights, rtol=1e-5)
    np.testing.assert_allclose(w.refine, PAPER.refine)
    text = out.read_text()
    assert "names = [" in text and "rigjax learn discrete" in text
    res2 = learn.run_learn("discrete", DISCRETE, None, variant="small", progress=False)
    assert "[discrete]" in capsys.readouterr().out
    np.testing.assert_allclose(res2.weights, res.weights)  # deterministic


def small_refine_params():
    return learn.refine_params(learn.load_config(REFINE, variant="small"))


def _fd(ex, theta, js, params, eps):
    return np.array([
        (learn.refine_loss(ex, theta + eps * e, joints0=js, params=params).loss
         - learn.refine_loss(ex, theta - eps * e, joints0=js, params=params).loss) / (2 * eps)
        for e in np.eye(4)
    ])  # fmt: skip


def _start_near_minimum(ex, theta, params):
    """The refinement's answer with ``params`` (None: production), jittered by 1e-4: the checked
    solve must move (from a start already within its tolerance it stops at once, the joints do not
    depend on the weights and every difference quotient is 0)."""
    j1 = learn.refine_loss(ex, theta, params=params).joints
    return j1, j1 + np.random.default_rng(0).normal(scale=1e-4, size=j1.shape)


def test_refine_gradient_matches_central_differences_tight_solve():
    """Implicit-adjoint gradient of the joint error w.r.t. the log-weights vs central differences,
    on one tight solve (``[small] refine_params``: no rounds, no continuation, tolerance 1e-12).
    Kinks (hard nearest medial sample) make single step sizes unreliable: the best of three must agree."""
    ex = learn.procedural_example("biped", 1, VAR)
    params = small_refine_params()
    theta = np.log(PAPER.refine)
    j1, js = _start_near_minimum(ex, theta, params)
    r = learn.refine_loss(ex, theta, joints0=js, params=params)
    assert r.converged and np.abs(r.joints - j1).max() < 1e-3
    errs = [np.abs(_fd(ex, theta, js, params, eps) - r.grad).max() / np.abs(r.grad).max()
            for eps in (3e-3, 1e-3, 3e-4)]  # fmt: skip
    assert min(errs) < 0.05, errs
    assert abs(r.grad.sum()) < 0.05 * np.abs(r.grad).max()  # the energy's scale does not move its minimiser


def test_refine_gradient_central_differences_production_solve():
    """The same check on the solve that carries the gradient in production: default RefineParams
    (candidates, temperatures, L-BFGS, ``final_rtol = final_atol = 1e-8``, ``final_max_steps``).

    Only the stop-gradient pre-solves (continuation, candidate rounds) are skipped (``max_rounds = 0``,
    ``tau_medial = 0``): the gradient treats them as constants, and their path is not a continuous
    function of the weights (measured on biped-1 from its discrete start: a 1e-7 change of one
    log-weight moves joints by up to 2e-3 and the loss by ~1e-6, while the gradient predicts 5e-13),
    so no difference quotient of the whole pipeline can check a gradient of size ~5e-6.

    Step and tolerance from the solve's resolution (measured): at tolerance 1e-8 the solve's answer
    wobbles by ~3e-7 in the joints, ~2e-9 in the loss (``noise`` below, measured again here), so a
    step ``eps`` carries a difference-quotient error ~noise / eps; above eps ~ 3e-3 the minimiser
    crosses kinks (hard nearest medial sample) and the quotient jumps (x60 off). eps = 1e-3 is the
    largest smooth step: measured error 13 % of max |g|, so 30 % is asserted, with the noise bound
    checked to be small enough for that to mean something."""
    ex = learn.procedural_example("biped", 1, VAR)
    params = dataclasses.replace(default_options().refine, max_rounds=0, tau_medial=0.0)
    theta = np.log(PAPER.refine)
    _, js = _start_near_minimum(ex, theta, None)
    r = learn.refine_loss(ex, theta, joints0=js, params=params)
    assert r.converged
    gmax = np.abs(r.grad).max()
    noise = max(abs(learn.refine_loss(ex, theta + 1e-7 * e, joints0=js, params=params).loss - r.loss)
                for e in np.eye(4)[:2])  # fmt: skip
    eps = 1e-3
    assert noise / eps < 0.5 * gmax, (noise, gmax)
    fd = _fd(ex, theta, js, params, eps)
    assert np.abs(fd - r.grad).max() < 0.3 * gmax, (fd, r.grad)
    big = np.abs(r.grad) > 0.5 * gmax
    assert np.all(np.sign(fd[big]) == np.sign(r.grad[big]))


def test_production_refine_from_its_own_answer_is_flagged_not_converged():
    """The full production refinement restarted at its own answer gives back the start (no lower
    energy found): a zero gradient that says nothing; refine_loss must not call it converged."""
    ex = learn.procedural_example("biped", 1, VAR)
    theta = np.log(PAPER.refine)
    j1 = learn.refine_loss(ex, theta).joints
    r = learn.refine_loss(ex, theta, joints0=j1)
    assert not r.converged and np.all(r.grad == 0)


def test_learn_refine_drops_unconverged_gradients(monkeypatch):
    """Defect: gradients of solves that did not converge were averaged in. With sgd (step = -lr * g)
    and fix_scale off, the step must be the converged example's gradient alone."""
    good, bad = (
        learn.Example(n, "procedural", None, None, None, np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)),
                      np.ones(1, bool), disc=object())
        for n in ("good", "bad")
    )  # fmt: skip
    g_good, g_bad = np.array([1.0, -2.0, 0.5, 0.0]), np.array([1e3, 1e3, -1e3, 1e3])

    def fake(ex, theta, joints0=None, params=None):
        conv = ex.name == "good"
        return refine_weights.RefineEval(1.0 if conv else 5.0, g_good if conv else g_bad, np.zeros((1, 3)),
                                         0 if conv else 8, conv)  # fmt: skip

    monkeypatch.setattr(refine_weights, "refine_loss", fake)
    s = learn.RefineSettings(iterations=1, learning_rate=0.1, optimizer="sgd", fix_scale=False, select="last")
    res = learn.learn_refine([good, bad], s, weights0=PAPER.refine)
    np.testing.assert_allclose(np.log(res.weights), np.log(PAPER.refine) - 0.1 * g_good)
    assert res.curve[0]["n_dropped"] == 1 and res.curve[0]["dropped"] == ["bad"]
    assert res.curve[0]["loss"] == pytest.approx(3.0)  # the loss still counts every example
    assert res.curve[0]["grad_norm"] == pytest.approx(np.linalg.norm(g_good))
    # every solve unconverged: no step at all (not a momentum step on a zero gradient)
    s = dataclasses.replace(s, optimizer="adam", iterations=2)
    res = learn.learn_refine([bad], s, weights0=PAPER.refine)
    np.testing.assert_allclose(res.weights, PAPER.refine)
    assert [c["n_dropped"] for c in res.curve] == [1, 1, 1]


def test_discrete_accuracy_is_the_predictions_not_the_oracles():
    """Defect: n_correct (and the best iterate chosen by it) came from the loss-augmented oracle's
    embedding, which is pulled towards wrong embeddings. With a large margin the oracle's top
    embedding is wrong where the plain search (the prediction) is right; the curve must report
    the prediction, i.e. what evaluate_discrete says with the same weights and beam."""
    exs = [learn.procedural_example("biped", s, VAR) for s in (1, 2)]
    cfg = learn.load_config(DISCRETE, overrides={"learn": {"iterations": 0, "margin": 2.0}})
    s = learn.discrete_settings(cfg)
    w = np.asarray(PAPER.discrete)
    res = learn.learn_discrete(exs, s, weights0=w)
    pred = learn.evaluate_discrete(exs, w, s.tau, beam_width=s.beam_width)
    oracle_correct = 0
    for ex in exs:
        aug = learn.loss_augmentation(ex.graph, ex.good, s.margin, s.tau, s.delta, s.delta_shape)
        top = best_embeddings(ex.graph, ex.reduced, k=s.beam_keep, weights=w, beam_width=s.beam_width,
                              augment=aug)[0][0]  # fmt: skip
        oracle_correct += bool(np.all(learn.site_distances(ex.graph, ex.good, top) < s.tau))
    assert pred["n_correct"] != oracle_correct  # the two differ here (else this test shows nothing)
    assert res.curve[0]["n_correct"] == pred["n_correct"]
    assert res.curve[0]["mean_dist"] == pytest.approx(np.mean([r["mean_dist"] for r in pred["rows"]]))


def test_run_learn_refine_small_writes_toml(tmp_path):
    out = tmp_path / "r.toml"
    res = learn.run_learn("refine", REFINE, out, variant="small", progress=False)
    w = load_options(out).weights
    np.testing.assert_allclose(w.refine, res.weights, rtol=1e-5)
    np.testing.assert_allclose(w.discrete, PAPER.discrete)
    assert len(res.curve) == 3 and all(np.isfinite(r["loss"]) for r in res.curve)
    assert np.mean(np.log(res.weights)) == pytest.approx(np.mean(np.log(PAPER.refine)))
    assert res.curve[res.extra["selected"]]["loss"] == min(r["loss"] for r in res.curve)


@pytest.mark.parametrize("shape", ["step", "ramp"])
def test_loss_augmentation_decomposes_delta(shape):
    """Summing the augmentation over an embedding's sites gives exactly margin * Delta."""
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, (12, 3))
    g = graph_from_edges(X, np.full(12, 0.05), [(i, i + 1) for i in range(11)])
    good = np.array([0, 3, 5, 7])
    aug = learn.loss_augmentation(g, good, margin=0.2, tau=0.3, shape=shape)
    for _ in range(20):
        sites = rng.integers(0, 12, 4)
        total = aug[np.arange(4), sites].sum()
        assert total == pytest.approx(0.2 * learn.structured_loss(g, good, sites, 0.3, "mean", shape))
    assert learn.loss_augmentation(g, good, 0.2, 0.3, kind="max") is None
    ends = np.array([False, True, False, True])  # delta_joints = "ends": only these count
    aug = learn.loss_augmentation(g, good, margin=0.2, tau=0.3, shape=shape, joints=ends)
    for _ in range(20):
        sites = rng.integers(0, 12, 4)
        want = 0.2 * learn.structured_loss(g, good, sites, 0.3, "mean", shape, joints=ends)
        assert aug[np.arange(4), sites].sum() == pytest.approx(want)
        brute = np.mean([learn.structured_loss(g, good[[c]], sites[[c]], 0.3, "mean", shape) for c in (1, 3)])
        assert want == pytest.approx(0.2 * brute)


def _oracle_top(ex, w, s):
    aug = learn.loss_augmentation(ex.graph, ex.good, s.margin, s.tau, s.delta, s.delta_shape)
    return best_embeddings(ex.graph, ex.reduced, k=s.beam_keep, weights=w, beam_width=s.beam_width,
                           augment=aug)[0][0]  # fmt: skip


def test_discrete_best_iterate_is_chosen_on_the_prediction(monkeypatch):
    """Defect: the "best iterate" was chosen by the loss-augmented oracle's accuracy. Here the
    prediction (the pipeline's search) is right only at the start weights and wrong after every fit,
    while the oracle's top embedding is wrong throughout (margin 2): select = best must give back the
    start weights (iteration 0), though the loss on the working sets is lower later."""
    exs = [learn.procedural_example("biped", s, VAR) for s in (1, 2)]
    over = {"learn": {"iterations": 2, "inner_steps": 50, "margin": 2.0}}
    cfg = learn.load_config(DISCRETE, overrides=over)
    s = learn.discrete_settings(cfg)
    w0 = np.asarray(PAPER.discrete)
    wrong = {ex.name: _oracle_top(ex, w0, s) for ex in exs}
    assert all(np.any(learn.site_distances(ex.graph, ex.good, wrong[ex.name]) >= s.tau) for ex in exs)
    seen = []

    def fake_predict(ex, w, beam_width, embedding):
        seen.append(beam_width)
        return ex.good if np.array_equal(w, w0) else wrong[ex.name]

    monkeypatch.setattr(learn_discrete_mod, "_predict", fake_predict)
    res = learn.learn_discrete(exs, s, weights0=w0)
    assert [r["n_correct"] for r in res.curve] == [2, 0, 0]
    assert not np.allclose(res.curve[-1]["weights"], w0)  # the fits moved (else nothing is tested)
    assert res.extra["pool_losses"][-1] < res.extra["pool_losses"][0]
    assert res.extra["selected"] == 0
    np.testing.assert_array_equal(res.weights, w0)
    assert set(seen) == {None}  # predict_beam_width = -1: the pipeline's own search


def test_learn_refine_excludes_a_real_unconverged_solve(monkeypatch):
    """Defect: gradients of solves that did not converge were averaged in. A real solve forced not to
    converge (``final_max_steps = 1``) has a finite, non-zero gradient that would move the step; the
    learner must leave it out, count and name it, and step on the converged example's gradient alone."""
    ex = learn.procedural_example("biped", 1, VAR)
    bad = dataclasses.replace(ex, name="bad")
    params = small_refine_params()
    starved = dataclasses.replace(params, final_max_steps=1)
    theta = np.log(PAPER.refine)
    r_good = learn.refine_loss(ex, theta, params=params)
    r_bad = learn.refine_loss(bad, theta, params=starved)
    assert r_good.converged and not r_bad.converged and r_bad.result != 0
    assert np.all(np.isfinite(r_bad.grad)) and np.linalg.norm(r_bad.grad - r_good.grad) > 1e-3 * np.abs(
        r_good.grad).max()  # averaging it in would change the step  # fmt: skip
    real = refine_weights.refine_loss

    def starving(e, th, joints0=None, params=None):
        return real(e, th, joints0=joints0, params=starved if e.name == "bad" else params)

    monkeypatch.setattr(refine_weights, "refine_loss", starving)
    s = learn.RefineSettings(iterations=1, learning_rate=0.1, optimizer="sgd", fix_scale=False, select="last")
    res = learn.learn_refine([ex, bad], s, weights0=PAPER.refine, refine=params)
    assert res.curve[0]["n_dropped"] == 1 and res.curve[0]["dropped"] == ["bad"]
    np.testing.assert_allclose(np.log(res.weights), theta - 0.1 * r_good.grad, rtol=1e-9, atol=1e-12)
    assert res.curve[0]["loss"] == pytest.approx((r_good.loss + r_bad.loss) / 2)


def test_fit_weights_scale_constraint():
    """scale = (direction, target, w_max): every iterate stays on w . direction = target (no clip
    active) and the loss still goes down; with w_max the weights are clipped."""
    rng = np.random.default_rng(3)
    pool = random_pool(rng, N=4, K=6)
    hyper = learn.Hyper(0.01, 0.8, 1.0)
    direction = np.asarray(pool.phi_good).mean(0)
    w0 = np.full(9, 0.03)
    target = float(w0 @ direction)
    sc = (jnp.asarray(direction), jnp.asarray(target), jnp.asarray(np.inf))
    w, _ = learn.fit_weights(jnp.asarray(w0), pool, hyper, 0.003, 100, "adam", sc)
    w = np.asarray(w)
    assert float(w @ direction) == pytest.approx(target, rel=1e-9)
    assert np.all(w >= 0) and not np.allclose(w, w0)
    assert float(learn.margin_loss(w, pool, hyper)[0]) < float(learn.margin_loss(w0, pool, hyper)[0])
    sc = (jnp.asarray(direction), jnp.asarray(target), jnp.asarray(0.031))
    w, _ = learn.fit_weights(jnp.asarray(w0), pool, hyper, 0.003, 100, "adam", sc)
    assert np.all(np.asarray(w) <= 0.031 + 1e-15)


def test_learn_discrete_uniform_start_keeps_the_papers_scale():
    """scale = "paper": the (uniform) start and every iterate keep the labels' mean penalty at the
    paper weights' (up to the max_ratio clip, which only lowers it)."""
    exs = [learn.procedural_example("biped", s, VAR) for s in (1, 2)]
    over = {"learn": {"iterations": 2, "inner_steps": 50, "scale": "paper", "max_ratio": 5.0}}
    cfg = learn.load_config(DISCRETE, overrides=over)
    res = learn.learn_discrete(exs, learn.discrete_settings(cfg), weights0=np.full(9, 0.1))
    direction, target, w_max = res.extra["scale"]
    phis = [score_embedding(ex.graph, ex.reduced, ex.good, PAPER.discrete)[1] for ex in exs]
    np.testing.assert_allclose(direction, np.mean(phis, axis=0), rtol=1e-9)
    assert target == pytest.approx(float(np.asarray(PAPER.discrete) @ direction))
    assert np.all(res.initial == res.initial[0]) and float(res.initial @ direction) == pytest.approx(target)
    for r in res.curve:
        w = np.asarray(r["weights"])
        assert float(w @ direction) <= target * (1 + 1e-9) and np.all(w <= w_max + 1e-12)
    assert float(res.weights @ direction) > 0.5 * target


def test_dev_artist_rigs_never_test():
    """Every dev artist rig (rigged/ dev models, rigged_more/), none of the test split."""
    names = learn_data.dev_rigged_models()
    test = set(splits()["test"]["rigged"])
    assert not test & set(names)
    assert {"cesium_man", "fox", "quaternius_wolf", "male_base_mesh"} <= set(names)
    for n in names:
        cfg = read_toml(packaged("correspondence", n + ".toml"))
        assert cfg["template"] and cfg.get("corpus", "rigged") in ("rigged", "rigged_more")
    n_more = sum(read_toml(p).get("corpus") == "rigged_more" and bool(read_toml(p).get("template"))
                 for p in packaged("correspondence").glob("*.toml"))  # fmt: skip
    assert len(names) == n_more + 4
    for n in ("quaternius_deer", "robot_expressive", "rigged_figure"):  # test models (rigged_test/, rigged/)
        with pytest.raises(ConfigError, match="never learn on test"):
            learn.rigged_example(n, require_shared())
    assert learn_data.family("quaternius_wolf") == "quaternius" and learn_data.family("fox") == "fox"
    assert learn_data.family("kaykit_knight") == "kaykit"


@pytest.mark.parametrize("name", ["quaternius_men_farmer", "quaternius_man_2017"])
def test_rigged_more_example_labels(name):
    """A rigged_more artist rig as an example (quaternius_man_2017 has an [input_rotation]): the
    refinement target is the artist joints in the pipeline's normalized upright frame (brute force:
    the correspondence's joints rotated and normalized by hand), unmapped toes masked; the label
    is the candidate sphere nearest each end's target, which lies within the artist's end segment."""
    shared = require_shared("corpus", "rigged_more", name)
    ex = learn.rigged_example(name, shared.parent.parent.parent)
    gt = ex.info["gt"]
    R = np.eye(3) if gt.input_rotation is None else gt.input_rotation
    V = ex.info["mesh"].vertices
    assert np.ptp(V, axis=0).max() == pytest.approx(0.9)  # the pipeline's normalisation
    pos = dict(zip(gt.all_names, gt.all_joints))
    mesh = ex.info["mesh"]
    for i, jn in enumerate(ex.skeleton.names):
        g = gt.correspondence.get(jn)
        assert ex.gt_mask[i] == bool(g)
        if g:  # brute force: rotate, then the normalized mesh's affine map from its input vertices
            np.testing.assert_allclose(ex.gt_joints[i], mesh.to_normalized(pos[g] @ R.T), atol=1e-9)
    names = list(ex.skeleton.names)
    # upright: the head above the hips above the ankles (template frame y up)
    assert ex.gt_joints[names.index("head"), 1] > ex.gt_joints[names.index("hips"), 1]
    assert ex.gt_joints[names.index("hips"), 1] > ex.gt_joints[names.index("lankle"), 1]
    cands = learn_data.candidate_sites(ex.graph, ex.reduced)
    for c in range(ex.reduced.n_joints):
        d = np.linalg.norm(ex.graph.centres[cands[c]] - ex.target[c], axis=1)
        assert ex.good[c] == cands[c][np.argmin(d)]
    L = 0.9
    assert np.all(np.linalg.norm(ex.graph.centres[ex.good] - ex.target, axis=1) < 0.05 * L)
    if not gt.correspondence.get("lfoot"):
        assert ex.info["end_targets"]["lfoot"].endswith(gt.correspondence["lankle"])
        ankle = ex.gt_joints[names.index("lankle")]
        foot_t = ex.target[list(ex.reduced.c_to_f).index(names.index("lfoot"))]
        assert foot_t[1] < ankle[1] + 0.02 and np.linalg.norm(foot_t - ankle) < 0.1 * L  # in the foot


def test_artist_config_small_runs(tmp_path):
    """configs/learn/artist.toml [small]: two artist rigs, writes a weights TOML on the paper's scale."""
    require_shared("corpus", "rigged_more", "quaternius_men_farmer")
    out = tmp_path / "a.toml"
    res = learn.run_learn("discrete", ARTIST, out, variant="small", progress=False,
                          shared=require_shared())  # fmt: skip
    w = load_options(out).weights
    np.testing.assert_allclose(w.discrete, res.weights, rtol=1e-5)
    direction, target, _ = res.extra["scale"]
    assert 0.5 * target < float(res.weights @ direction) <= target * (1 + 1e-9)


def test_delta_joints_ends_are_the_leaves():
    ex = learn.procedural_example("biped", 1, VAR)
    s = learn.discrete_settings(learn.load_config(DISCRETE, overrides={"learn": {"delta_joints": "ends"}}))
    sel = learn_discrete_mod.delta_joints(ex, s)
    names = [ex.skeleton.names[f] for f in ex.reduced.c_to_f]
    assert sorted(n for n, k in zip(names, sel) if k) == sorted(["head", "lfoot", "rfoot", "lhand", "rhand"])
    s_all = dataclasses.replace(s, delta_joints="all")
    assert learn_discrete_mod.delta_joints(ex, s_all).all()


def test_completed_label_stays_in_the_search_space():
    """The completed label of an artist rig: the ends as the nearest label, each inner joint a candidate
    sphere within INNER_RADIUS of its artist target, and no worse under uniform weights than the nearest
    label (which is one of the enumerated combinations)."""
    shared = require_shared("corpus", "rigged_more", "quaternius_men_farmer")
    ex = learn.rigged_example("quaternius_men_farmer", shared.parent.parent.parent)
    good, how = learn_data._complete(ex.graph, ex.skeleton, ex.reduced, ex.target, ex.good)
    assert how == "completed"
    cands = learn_data.candidate_sites(ex.graph, ex.reduced)
    leaf = [f not in list(ex.skeleton.parents) for f in ex.reduced.c_to_f]
    for c in range(ex.reduced.n_joints):
        assert good[c] in cands[c]
        if leaf[c]:
            assert good[c] == ex.good[c]
        else:
            assert np.linalg.norm(ex.graph.centres[good[c]] - ex.target[c]) <= learn_data.INNER_RADIUS
    uni = np.full(9, float(np.mean(PAPER.discrete)))
    pen = score_embedding(ex.graph, ex.reduced, good, uni)[0]
    assert pen <= score_embedding(ex.graph, ex.reduced, ex.good, uni)[0] + 1e-12
    with pytest.raises(ConfigError, match="label"):
        learn.rigged_example("quaternius_men_farmer", shared.parent.parent.parent, label="median")


def test_examples_built_on_worker_processes_equal_the_in_process_ones(monkeypatch):
    """``build_examples(jobs=2)`` (the batch runner, issue 14) gives the same examples, in order."""
    data = {"sources": ["procedural"], "biped_seeds": [1], "quadruped_seeds": [2], "variation": 0.15}
    here = learn.build_examples(data, jobs=1)
    calls = []
    run = learn_data.run_tasks
    monkeypatch.setattr(learn_data, "run_tasks", lambda *a, **k: calls.append(k) or run(*a, **k))
    there = learn.build_examples(data, jobs=2)
    assert calls and calls[0]["jobs"] == 2  # the pool ran them
    assert [e.name for e in there] == [e.name for e in here] == ["biped-1", "quadruped-2"]
    for a, b in zip(here, there):
        np.testing.assert_array_equal(a.good, b.good)
        np.testing.assert_allclose(a.target, b.target, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.graph.centres, b.graph.centres, rtol=0, atol=1e-12)
