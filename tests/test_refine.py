"""Embedding refinement: the four penalties against a direct transcription of the released code's
formulas, the smoothing bound, the certified nearest-medial search, the solve (never worse, errors),
implicit gradients against central differences, batching, and the dev reference meshes."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import REFERENCE, require_shared

from rigjax import RefinementError, Skeleton, load_skeleton
from rigjax import refine as R
from rigjax.field import build_distance_field
from rigjax.mesh import load_mesh
from rigjax.params import default_options
from rigjax.spheres import medial_samples

HUMAN = load_skeleton("human")
W = np.array([15000.0, 0.25, 2.0, 1.0])
REF = default_options().refine


def ref_params(**kw):
    return dataclasses.replace(REF, **kw)


# ---- stand-in fields (pytrees with a JAX .sdf, the DistanceField protocol) -------------------------


class CapsuleField(eqx.Module):
    """Exact signed distance to a capsule (segment a-b, radius r), negative inside."""

    a: jax.Array
    b: jax.Array
    r: jax.Array

    def sdf(self, x):
        x = jnp.asarray(x)
        ab = self.b - self.a
        t = jnp.clip(jnp.sum((x - self.a) * ab, axis=-1) / jnp.sum(ab**2), 0.0, 1.0)
        q = self.a + t[..., None] * ab
        return jnp.sqrt(jnp.sum((x - q) ** 2, axis=-1) + 1e-30) - self.r

    def sdf_np(self, x):
        return np.asarray(self.sdf(jnp.asarray(x)))


class BlobField(eqx.Module):
    """A smooth pseudo distance sum_k a_k (x - c)_k^2 / (2 r) - r / 2 (negative inside an ellipsoid)."""

    c: jax.Array
    r: jax.Array
    a: jax.Array

    def sdf(self, x):
        return jnp.sum(self.a * (jnp.asarray(x) - self.c) ** 2, axis=-1) / (2.0 * self.r) - 0.5 * self.r


def _capsule():
    return CapsuleField(jnp.array([0.5, 0.2, 0.5]), jnp.array([0.5, 0.8, 0.5]), jnp.array(0.12))


def _capsule_medial(n=2000, seed=0):
    """Points near the capsule's axis (a noisy medial cloud)."""
    rng = np.random.default_rng(seed)
    t = rng.random(n)
    p = np.array([0.5, 0.2, 0.5]) + t[:, None] * np.array([0.0, 0.6, 0.0])
    return p + rng.normal(scale=0.004, size=(n, 3))


def _human_in_capsule(seed=0, noise=0.01):
    """The human template squeezed into the capsule (x scaled 0.4), jittered."""
    rng = np.random.default_rng(seed)
    t = HUMAN.scaled_positions.copy()
    j = t * np.array([0.4, 1.2, 0.4]) + np.array([0.5, 0.52, 0.5])
    return j + rng.normal(scale=noise, size=j.shape)


# ---- an independent transcription of the released code's energy (pinocchio-notes 1.9) --------------


def original_energy(m, s, parents, sym, sdf, medial, w):
    """Plain-Python loops over bones and samples, ``math.acos``, no smoothing, brute-force nearest."""
    total = 0.0
    for i in range(1, len(parents)):
        p = parents[i]
        surf = 0.0
        for k in range(10):
            f = k / 10.0
            x = m[i] * (1 - f) + m[p] * f
            med = math.sqrt(np.min(np.sum((medial - x) ** 2, axis=1)))
            depth = -float(sdf(x[None])[0])
            pen = min(med, 0.001 + max(0.0, 0.05 - depth)) ** 2
            if pen > 0.003**2:
                surf += pen / 10.0
        opt_sq = float(np.sum((s[i] - s[p]) ** 2))
        dot = float(np.dot(m[i] - m[p], s[i] - s[p]))
        dist_sq = max(-10.0, dot) ** 2 / opt_sq
        length = max(0.5, (1e-4 + opt_sq) / (1e-4 + dist_sq))
        ang = 0.0
        if dist_sq > 1e-16:
            c = dot / math.sqrt(opt_sq * float(np.sum((m[i] - m[p]) ** 2)))
            a = 0.0 if c >= 1 - 1e-8 else 0.5 * math.acos(min(1.0, max(-1.0, c)))
            ang = (0.3 + a) ** 3 * (10.0 if c < 0 else 1.0)
        symv = 0.0
        if sym[i] != -1:
            j = sym[i]
            s_sq = float(np.sum((m[j] - m[parents[j]]) ** 2))
            symv = max(1.05, max(dist_sq / (0.001 + s_sq), s_sq / (0.001 + dist_sq)))
        total += w[0] * surf + w[1] * length + w[2] * ang + w[3] * symv
    return total


def test_hard_energy_matches_the_original_formulas():
    field = _capsule()
    medial = _capsule_medial(500)
    t = HUMAN.scaled_positions
    for seed in range(3):
        m = _human_in_capsule(seed, noise=0.02)
        m[7] = m[6] + np.array([0.03, 0.0, 0.0])  # foot bone perpendicular to its template: skipped angle
        m[16] = m[15] - (t[16] - t[15]) * 0.8  # a reversed arm bone: the x10 branch
        ours = R.refinement_energy(m, t, HUMAN.parents, HUMAN.symmetric, field, medial, W, smooth=False)
        ours = float(ours)
        ref = original_energy(m, t, HUMAN.parents, HUMAN.symmetric, field.sdf_np, medial, W)
        assert ours == pytest.approx(ref, rel=1e-10)
    # the weights enter linearly
    terms = np.asarray(R.refinement_terms(m, t, HUMAN.parents, HUMAN.symmetric, field, medial, smooth=False))
    assert float(terms @ W) == pytest.approx(ref, rel=1e-10)


def test_smoothing_bound_holds_and_is_small_away_from_switches():
    field = _capsule()
    medial = _capsule_medial(500)
    t = HUMAN.scaled_positions
    args = (t, HUMAN.parents, HUMAN.symmetric, field, medial, W)
    for seed in range(6):
        m = _human_in_capsule(seed, noise=0.03)
        if seed == 5:
            m[7] = m[6] + np.array([0.03, 0.0, 0.0])  # exactly perpendicular: the hard form skips it
        e_s = float(R.refinement_energy(m, *args))
        e_h = float(R.refinement_energy(m, *args, smooth=False))
        bound, per = R.smoothing_bound(m, *args)
        assert abs(e_s - e_h) <= bound + 1e-12
        assert per.shape == (4,) and np.all(per >= 0)
    # Temperatures 100x smaller: the bound (and the difference) shrink.
    small = ref_params(**{k: getattr(REF, k) / 100 for k in ("tau_distance", "tau_gate", "tau_ratio",
                                                             "tau_angle", "tau_flip")})  # fmt: skip
    m = _human_in_capsule(1, noise=0.03)
    b_small, _ = R.smoothing_bound(m, *args, params=small)
    b_default, _ = R.smoothing_bound(m, *args)
    e_s = float(R.refinement_energy(m, *args, params=small))
    e_h = float(R.refinement_energy(m, *args, smooth=False))
    assert abs(e_s - e_h) <= b_small + 1e-12
    assert b_small < b_default


def test_refine_params_change_the_energy():
    """The RefineParams object is what the energy uses: the dead zone, the sample count and the
    length floor each move the terms they enter (and only those)."""
    field = _capsule()
    medial = _capsule_medial(500)
    m = _human_in_capsule(2, noise=0.03)
    args = (m, HUMAN.scaled_positions, HUMAN.parents, HUMAN.symmetric, field, medial)
    base = np.asarray(R.refinement_terms(*args, smooth=False))
    np.testing.assert_array_equal(np.asarray(R.refinement_terms(*args, params=REF, smooth=False)), base)
    no_dead = np.asarray(R.refinement_terms(*args, params=ref_params(dead_zone=0.0), smooth=False))
    assert no_dead[0] > base[0] and np.array_equal(no_dead[1:], base[1:])
    fewer = np.asarray(R.refinement_terms(*args, params=ref_params(samples_per_bone=5), smooth=False))
    assert fewer[0] != base[0] and np.array_equal(fewer[1:], base[1:])
    floor = np.asarray(R.refinement_terms(*args, params=ref_params(length_floor=10.0), smooth=False))
    assert floor[1] >= 10.0 * (len(HUMAN.parents) - 1) - 1e-9 and floor[1] > base[1]


def test_certified_candidates_give_the_exact_nearest():
    field = _capsule()
    medial = R.pad_medial(_capsule_medial(3000), k=1024)
    topo = R.topology(HUMAN.parents, HUMAN.symmetric)
    cfg = REF
    child, parent, _, _ = topo.arrays()
    t = jnp.asarray(HUMAN.scaled_positions)

    @jax.jit
    def check(m, cand):
        x = R._bone_samples(m, child, parent, cfg)
        d_c = R._nearest_d2_cand(x, cand)
        d_e = R._nearest_d2_brute(x, medial)
        v_c = R._pieces(m, t, field, d_c, topo, cfg)["v"]
        v_e = R._pieces(m, t, field, d_e, topo, cfg)["v"]
        return d_c, d_e, v_c, v_e, R._certified(m, cand, field, topo, cfg)

    cands = jax.jit(lambda m: R._candidates(m, medial, topo, cfg))
    rng = np.random.default_rng(3)
    n_cert = 0
    for seed in range(3):
        m0 = jnp.asarray(_human_in_capsule(seed))
        cand = cands(m0)
        for scale in (0.0, 0.005, 0.02, 0.05):
            m = m0 + scale * rng.normal(size=m0.shape)
            d_c, d_e, v_c, v_e, ok = (np.asarray(a) for a in check(m, cand))
            assert np.all(d_c >= d_e - 1e-15)  # a subset can only be farther
            # certified: the sample's v = smin(medDist, cap') is the exact one (to tau e^-20)
            np.testing.assert_allclose(v_c[ok], v_e[ok], rtol=0, atol=1e-12)
            n_cert += ok.sum()
            if scale == 0.0:
                assert ok.all()
    assert n_cert > 0


def test_refine_lowers_the_energy_and_reports():
    field = _capsule()
    medial = _capsule_medial(3000)
    j0 = _human_in_capsule(0, noise=0.01)
    out, rep = R.refine_embedding(j0, HUMAN, field, medial)
    assert out.shape == j0.shape and np.all(np.isfinite(out))
    for key in ("status", "result", "steps", "rounds", "certified", "energy_initial", "energy_final",
                "hard_energy_initial", "hard_energy_final", "returned_start"):  # fmt: skip
        assert key in rep
    assert rep["energy_final"] <= rep["energy_initial"]
    assert rep["energy_final"] < 0.8 * rep["energy_initial"]
    assert rep["certified"] and rep["steps"] > 0
    assert rep["status"] in ("successful", "nonlinear_max_steps_reached")
    # the reported energies are the module's energies at the returned joints
    e = float(R.refinement_energy(out, HUMAN.scaled_positions, HUMAN.parents, HUMAN.symmetric, field,
                                  R.pad_medial(medial)))  # fmt: skip
    assert e == pytest.approx(rep["energy_final"], rel=1e-9)
    # refining a refined embedding never makes it worse
    out2, rep2 = R.refine_embedding(out, HUMAN, field, medial)
    assert rep2["energy_final"] <= rep2["energy_initial"] <= rep["energy_final"] * (1 + 1e-9)
    # a solver stopped early still never ends above its start
    _, rep3 = R.refine_embedding(j0, HUMAN, field, medial, params=ref_params(max_steps=2, max_rounds=1))
    assert rep3["energy_final"] <= rep3["energy_initial"]
    assert rep3["steps"] < rep["steps"] and rep3["rounds"] <= 1


class NanField(eqx.Module):
    """A broken field: NaN everywhere."""

    c: jax.Array

    def sdf(self, x):
        return jnp.sum(jnp.asarray(x) * 0.0, axis=-1) + self.c * jnp.nan


def test_nonfinite_and_bad_input_raise():
    field = _capsule()
    medial = _capsule_medial(2000)
    j0 = _human_in_capsule(0)
    bad = j0.copy()
    bad[3] = np.nan
    with pytest.raises(RefinementError):
        R.refine_embedding(bad, HUMAN, field, medial)
    with pytest.raises(RefinementError):
        R.refine_embedding(j0, HUMAN, NanField(jnp.array(1.0)), medial, params=ref_params(max_steps=3))
    with pytest.raises(ValueError):
        R.refine_embedding(j0[:5], HUMAN, field, medial)
    with pytest.raises(ValueError):
        R.refine_embedding(j0, HUMAN, field, medial, weights=[1.0, 2.0])
    with pytest.raises(TypeError, match="RefineParams"):
        R.refine_embedding(j0, HUMAN, field, medial, params={"max_steps": 3})


# ---- differentiability -----------------------------------------------------------------------------

#: A small "Y": root, spine, two symmetric arms (exercises all four terms).
Y_SKELETON = Skeleton(
    name="y",
    names=("root", "spine", "left", "right"),
    parents=(-1, 0, 1, 1),
    positions=np.array([[0.0, 0.0, 0.0], [0.01, 0.07, 0.0], [-0.04, 0.1, 0.01], [0.09, 0.13, 0.0]]),
    symmetric=(-1, -1, -1, 2),
    feet=(False,) * 4,
    fat=(False,) * 4,
    scale=1.0,
)

#: Parameters for smooth, well-posed problems: no dead zone, tight tolerances, small candidate sets.
SMOOTH = ref_params(
    candidates=16,
    group_candidates=8,
    dead_zone=0.0,
    final_rtol=1e-13,
    final_atol=1e-13,
    final_max_steps=2000,
    rtol=1e-10,
    atol=1e-10,
    max_steps=2000,
)


def _blob_problem(seed=0, n_medial=64):
    """The Y in a smooth blob with every medial sample far away (v = the depth cap): a unique minimum."""
    rng = np.random.default_rng(seed)
    field = BlobField(jnp.asarray(0.5 + 0.02 * rng.normal(size=3)), jnp.asarray(0.08 + 0.01 * rng.random()),
                      jnp.array([3.0, 0.3, 1.0]))  # fmt: skip
    j0 = Y_SKELETON.positions + np.array([0.47, 0.42, 0.5]) + 0.005 * rng.normal(size=(4, 3))
    medial = np.full((n_medial, 3), 5.0) + rng.random((n_medial, 3))
    return field, j0, medial


def test_implicit_gradient_matches_central_differences():
    field, j0, medial = _blob_problem()
    par, sym = Y_SKELETON.parents, Y_SKELETON.symmetric
    w0 = jnp.array([150.0, 0.25, 2.0, 1.0])
    c = jnp.asarray(np.random.default_rng(1).normal(size=j0.shape))

    def loss(w, t):
        out, _ = R.refine_joints(j0, t, par, sym, field, medial, w, params=SMOOTH)
        return jnp.sum(c * out)

    t0 = jnp.asarray(Y_SKELETON.positions)
    out, rep = R.refine_joints(j0, t0, par, sym, field, medial, w0, params=SMOOTH)
    assert int(rep["result"]) == int(R.optx.RESULTS.successful._value)
    assert float(rep["energy_final"]) < float(rep["energy_initial"])
    gw, gt = jax.jit(jax.grad(loss, argnums=(0, 1)))(w0, t0)
    gw, gt = np.asarray(gw), np.asarray(gt)
    assert np.all(np.isfinite(gw)) and np.all(np.isfinite(gt)) and np.abs(gw).max() > 0
    # Central differences with relative steps of 1e-3: the solves stop at ~1e-10 in the loss (a line
    # search on values cannot resolve y better than ~sqrt(machine eps)), so smaller steps are noise.
    loss_j = jax.jit(loss)
    for k in range(4):
        eps = 1e-3 * float(w0[k])
        e = jnp.zeros(4).at[k].set(eps)
        fd = (float(loss_j(w0 + e, t0)) - float(loss_j(w0 - e, t0))) / (2 * eps)
        assert gw[k] == pytest.approx(fd, rel=3e-2, abs=1e-5 * np.abs(gw).max())
    for j, a in ((1, 0), (2, 1), (3, 2), (3, 0)):
        eps = 1e-4
        e = jnp.zeros_like(t0).at[j, a].set(eps)
        fd = (float(loss_j(w0, t0 + e)) - float(loss_j(w0, t0 - e))) / (2 * eps)
        assert gt[j, a] == pytest.approx(fd, rel=2e-3, abs=1e-5 * np.abs(gt).max())


# ---- batching -----------------------------------------------------------------------------------------


def test_batch_equals_one_by_one():
    """Three well-posed problems (fields of one type, 64 / 100 / 300 medial samples) in one call."""
    problems = [_blob_problem(seed, n) for seed, n in ((1, 64), (2, 100), (3, 300))]
    out, reps = R.refine_batch([p[1] for p in problems], Y_SKELETON, [p[0] for p in problems],
                               [p[2] for p in problems], params=SMOOTH)  # fmt: skip
    assert out.shape == (3, 4, 3) and len(reps) == 3
    same_bucket = dataclasses.replace(SMOOTH, medial_bucket=512)  # one compile for the three single calls
    for i, (field, j0, medial) in enumerate(problems):
        single, rep = R.refine_embedding(j0, Y_SKELETON, field, medial, params=same_bucket)
        np.testing.assert_allclose(out[i], single, atol=1e-8)
        assert reps[i]["energy_final"] == pytest.approx(rep["energy_final"], rel=1e-10)
        assert reps[i]["energy_final"] < reps[i]["energy_initial"]


# ---- the dev reference meshes ---------------------------------------------------------------------


def _reference_case(name):
    folder = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
    path = require_shared("corpus", folder, f"{name}.obj")
    require_shared("reference", "pinocchio", f"{name}_refined_normalized.txt")
    mesh = load_mesh(path)
    field = build_distance_field(mesh)
    medial = medial_samples(field).centres
    lines = (REFERENCE / f"{name}_discrete.txt").read_text().splitlines()
    j0 = np.array([[float(v) for v in ln.split()[2:5]] for ln in lines if ln.startswith("f ")])
    ref = np.loadtxt(REFERENCE / f"{name}_refined_normalized.txt")
    log = (REFERENCE / f"{name}_log.txt").read_text().splitlines()
    energies = [float(ln.split("=")[1]) for ln in log if ln.startswith("E =")]
    return field, medial, j0, ref[:, 1:4], energies


SLOW_MESHES = ["cheb", "Model1", "Model2", "Model3", "Model4", "Model5", "Model6", "Model7"]


@pytest.mark.parametrize(
    "name", ["test", "Model8"] + [pytest.param(n, marks=pytest.mark.slow) for n in SLOW_MESHES]
)
def test_reference_mesh(name):
    field, medial, j0, ref, energies = _reference_case(name)
    t, par, sym = HUMAN.scaled_positions, HUMAN.parents, HUMAN.symmetric
    med = R.pad_medial(medial)
    # Our hard forms at the discrete embedding reproduce the original's first logged energy (the field
    # and medial samples are rigjax's own, so only up to their differences).
    e_discrete = float(R.refinement_energy(j0, t, par, sym, field, med, smooth=False))
    assert e_discrete == pytest.approx(energies[0], rel=5e-3)
    out, rep = R.refine_embedding(j0, HUMAN, field, medial)
    d = np.linalg.norm(out - ref, axis=1)
    assert np.median(d) <= 0.015
    assert rep["certified"]
    e_at_ref = float(R.refinement_energy(ref, t, par, sym, field, med))
    assert rep["energy_final"] <= e_at_ref
    assert rep["energy_final"] <= rep["energy_initial"]


@pytest.mark.slow
def test_reference_batch_equals_one_by_one():
    """Two reference meshes (octrees of different sizes, padded) in one vmapped call.

    Under vmap XLA may order a reduction differently (1e-13 in a gradient); the solver stops within
    its tolerance inside flat valleys (dead zone, length floor), so the joints agree to the solver's
    resolution, not to rounding: energies to 1e-3, joints to 5e-3 (the quality bound is 0.015).
    """
    cases = [_reference_case(n) for n in ("test", "Model8")]
    out, reps = R.refine_batch([c[2] for c in cases], HUMAN, [c[0] for c in cases], [c[1] for c in cases])
    for i, c in enumerate(cases):
        single, rep = R.refine_embedding(c[2], HUMAN, c[0], c[1], params=ref_params(medial_bucket=16384))
        assert np.abs(out[i] - single).max() <= 5e-3
        assert reps[i]["energy_final"] == pytest.approx(rep["energy_final"], rel=1e-3)
        assert reps[i]["certified"] and np.median(np.linalg.norm(out[i] - c[3], axis=1)) <= 0.015
