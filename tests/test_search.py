"""Discrete search: candidate sites, path splitting, exactness against exhaustive enumeration,
admissibility of the heuristic, beam vs exact, hints, failures, and the original's embeddings on
the dev reference meshes."""

import dataclasses
import itertools
import time

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_shared
from test_penalties import W, random_graph, stick_graph, tiny_skeleton

from rigjax import penalties as P
from rigjax import search
from rigjax.errors import ConfigError, EmbeddingError, SkeletonError
from rigjax.graph import graph_from_edges
from rigjax.params import default_options, options_from_dict
from rigjax.skeleton import load_skeleton, reduce_skeleton

HUMAN = reduce_skeleton(load_skeleton("human"))
EMB = default_options().embedding


def emb_params(**kw):
    return dataclasses.replace(EMB, **kw)


def reference(name):
    ref = require_shared("reference", "pinocchio")
    S = np.loadtxt(ref / f"{name}_spheres.txt")
    E = np.loadtxt(ref / f"{name}_graph_edges.txt", dtype=int)
    g = graph_from_edges(S[:, :3], S[:, 3], E)
    c, f = {}, {}
    for line in open(ref / f"{name}_discrete.txt"):
        t = line.split()
        if t and t[0] == "c":
            c[int(t[1])] = int(t[2])
        elif t and t[0] == "f":
            f[int(t[1])] = [float(x) for x in t[2:5]]
    log = open(ref / f"{name}_log.txt").read()
    extrem = fat = residual = None
    for line in log.splitlines():
        if line.startswith("Extrem, fat verts"):
            extrem, fat = (int(x) for x in line.split()[-2:])
        if line.startswith("Found: residual"):
            residual = float(line.split("=")[1])
    sites = np.array([c[i] for i in sorted(c)])
    joints = np.array([f[i] for i in sorted(f)])
    return g, sites, joints, extrem, fat, residual


# ----------------------------------------------------------------------------------------------
# Candidate sites


def limb_bruteforce(graph):
    X, R = graph.centres, graph.radii
    out = []
    for i in range(graph.n):
        ok = False
        for e1 in graph.neighbours[i]:
            cont = False
            for e2 in graph.neighbours[i]:
                if R[i] <= 2 * R[e2]:
                    a = (X[e2] - X[i]) / np.linalg.norm(X[e2] - X[i])
                    b = (X[i] - X[e1]) / np.linalg.norm(X[i] - X[e1])
                    if a @ b > 0.8:
                        cont = True
            ok |= not cont
        out.append(ok)
    return np.array(out, dtype=bool)


@pytest.mark.parametrize("seed", [0, 1])
def test_limb_vertices_bruteforce(seed):
    g = random_graph(np.random.default_rng(seed), 40, extra=1.5)
    np.testing.assert_array_equal(search.limb_vertices(g), limb_bruteforce(g))


@pytest.mark.parametrize("name", ["test", "cheb", "Model1", "Model5", "Model7"])
def test_candidate_counts_match_original_log(name):
    g, _, _, extrem, fat, _ = reference(name)
    limb = search.limb_vertices(g)
    assert int(limb.sum()) == extrem
    np.testing.assert_array_equal(limb, limb_bruteforce(g))
    assert int(search.fat_vertices(g, 50).sum()) == fat
    cands = search.candidate_sites(g, HUMAN)
    names = [HUMAN.full.names[f] for f in HUMAN.c_to_f]
    for c, name_c in enumerate(names):
        expect = fat if name_c in ("shoulders", "hips", "head") else extrem  # head: leaf and fat
        assert len(cands[c]) == expect


def test_fat_vertices_ties_and_small_graphs():
    radii = np.array([5, 4, 4, 4, 3, 2, 1], float)
    g = graph_from_edges(np.random.default_rng(0).random((7, 3)), radii, [(i, i + 1) for i in range(6)])
    np.testing.assert_array_equal(search.fat_vertices(g, 2), radii >= 4)  # ties at the cutoff kept
    assert search.fat_vertices(g, 50).all()


# ----------------------------------------------------------------------------------------------
# Path splitting


def test_split_paths_by_hand():
    red = tiny_skeleton()  # chain s -> b -> h, fractions 0.5 / 0.5; h -> lk -> lf: 0.316/0.3
    pts = np.array([[0, 1, 0], [0, 0.9, 0], [0, 0.6, 0], [0.2, 0.2, 0], [0.1, 0.1, 0], [0.3, 0.0, 0]])
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (3, 5), (0, 4)]
    g = graph_from_edges(pts, np.full(6, 0.01), edges)
    sites = [0, 2, 4, 5, 1]  # s, h, lf, rf, hd
    J = search.split_paths(g, red, sites)
    full = red.full
    # b halfway along path 0 -> 1 -> 2 (length 0.4): at arc 0.2, i.e. (0, 0.8, 0).
    np.testing.assert_allclose(J[full.index("b")], [0, 0.8, 0], atol=1e-12)
    for name, site in zip(("s", "h", "lf", "rf", "hd"), sites):
        np.testing.assert_allclose(J[full.index(name)], pts[site])
    # lk on path h(2) -> 3 -> 4 at fraction 0.316/0.616 of its length.
    path = g.path(2, 4)
    assert path == [2, 3, 4]
    seg = [np.linalg.norm(pts[3] - pts[2]), np.linalg.norm(pts[4] - pts[3])]
    f = np.hypot(0.1, 0.3) / (np.hypot(0.1, 0.3) + 0.3)
    s = f * sum(seg)
    expect = (
        pts[2] + (pts[3] - pts[2]) * s / seg[0]
        if s <= seg[0]
        else pts[3] + (pts[4] - pts[3]) * (s - seg[0]) / seg[1]
    )
    np.testing.assert_allclose(J[full.index("lk")], expect, atol=1e-12)


@pytest.mark.parametrize("name", ["test", "Model1", "Model7"])
def test_split_paths_matches_original(name):
    g, sites, joints, *_ = reference(name)
    np.testing.assert_allclose(search.split_paths(g, HUMAN, sites), joints, atol=2e-6)


# ----------------------------------------------------------------------------------------------
# Exactness: the unbounded search returns the minimum over exhaustive enumeration


def exhaustive(graph, red, cands, weights=W):
    """Minimum total penalty over *every* assignment of candidate sites (no pruning), scored by the
    public kernel one joint at a time given the joints before it. Returns (best, argmin list, all
    feasible totals, the assignments (A, C), their per-joint totals (A, C-1))."""
    C = red.n_joints
    assign = np.array(list(itertools.product(*cands)), dtype=np.int32)  # (A, C)
    A = len(assign)
    rows = A * (C - 1)
    joint = np.tile(np.arange(1, C, dtype=np.int32), A)
    match = np.repeat(assign, C - 1, axis=0)
    match[np.arange(C)[None, :] >= joint[:, None]] = -1
    cand = assign[:, 1:].reshape(-1, 1)
    ga, sa, pp = P.graph_arrays(graph), P.skel_arrays(red), P.penalty_params()
    totals = np.empty(rows)
    step = 8192
    for s in range(0, rows, step):
        e = min(rows, s + step)
        pad = step - (e - s)
        t, _ = P.score_candidates(
            ga,
            sa,
            pp,
            jnp.asarray(weights),
            jnp.asarray(np.pad(joint[s:e], (0, pad))),
            jnp.asarray(np.pad(match[s:e], ((0, pad), (0, 0)), constant_values=-1)),
            jnp.asarray(np.pad(cand[s:e], ((0, pad), (0, 0)), constant_values=-1)),
        )
        totals[s:e] = np.asarray(t)[: e - s, 0]
    per = totals.reshape(A, C - 1)
    total = per.sum(axis=1)
    feasible = np.all(per < 2.0, axis=1) & (total < 1.0)
    if not feasible.any():
        return None, [], total[feasible], assign, per
    best = total[feasible].min()
    arg = [assign[i] for i in np.flatnonzero(feasible & (total <= best + 1e-12))]
    return best, arg, total[feasible], assign, per


PARAMS_SMALL = emb_params(fat_count=6)


def small_problem(seed):
    rng = np.random.default_rng(seed)
    red = tiny_skeleton()
    g = stick_graph(rng, red, per_bone=2, jitter=0.03, extra=5)
    return g, red


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_exact_search_equals_exhaustive_enumeration(seed):
    g, red = small_problem(seed)
    cands = search.candidate_sites(g, red, PARAMS_SMALL)
    best, args, feasible, _, _ = exhaustive(g, red, cands)
    assert best is not None and len(feasible) > 10  # a non-trivial problem
    for params, width in (
        (PARAMS_SMALL, None),  # the default: seed beam + best-first branch and bound with a budget
        (PARAMS_SMALL, 0),
        (dataclasses.replace(PARAMS_SMALL, exact_seed_beam=0, pop_batch=1), 0),  # plain best-first A*
        (dataclasses.replace(PARAMS_SMALL, exact_seed_beam=0, pop_batch=7, kernel_chunk=64, state_pad=8), 0),
    ):
        e = search.discrete_embed(g, red, beam_width=width, params=params)
        assert e.report["optimal"] is True and e.report["beam_width"] == 0
        assert e.report["lower_bound"] == pytest.approx(e.penalty, rel=1e-12)
        assert e.penalty == pytest.approx(best, rel=1e-12, abs=1e-15)
        assert any(np.array_equal(e.sites, a) for a in args)
        total, basis = search.score_embedding(g, red, e.sites)
        assert total == pytest.approx(e.penalty, rel=1e-12)
        assert float(W @ basis) == pytest.approx(total, rel=1e-12)
    # A beam wide enough to keep every state is exhaustive too; a narrow one is never better.
    wide = search.discrete_embed(g, red, beam_width=10**6, params=PARAMS_SMALL)
    assert wide.penalty == pytest.approx(best, rel=1e-12) and not wide.report["beam_exhausted"]
    assert wide.report["optimal"] is True  # nothing dropped: exhaustive
    narrow = search.discrete_embed(g, red, beam_width=1, params=PARAMS_SMALL)
    assert narrow.penalty >= best - 1e-15 and narrow.report["optimal"] is None


@pytest.mark.parametrize("seed", [0, 2])
def test_out_of_budget_returns_a_valid_embedding_not_proved(seed):
    """A budget too small for the proof: the best found (the seed beam's, or better) comes back,
    ``optimal`` False, with a lower bound below the true optimum."""
    g, red = small_problem(seed)
    best, *_ = exhaustive(g, red, search.candidate_sites(g, red, PARAMS_SMALL))
    for params, why in (
        (dataclasses.replace(PARAMS_SMALL, exact_seed_beam=1, exact_time_limit=1e-12), "time"),
        (dataclasses.replace(PARAMS_SMALL, exact_seed_beam=1, pop_batch=1, exact_max_expansions=1),
         "expansions"),
    ):
        e = search.discrete_embed(g, red, params=params)
        assert e.report["optimal"] is False and e.report["stopped_by"] == why
        assert e.report["lower_bound"] <= best + 1e-12 and e.penalty >= best - 1e-12
        total, basis = search.score_embedding(g, red, e.sites)
        assert total == pytest.approx(e.penalty, rel=1e-12) and total < EMB.budget
        assert e.joints.shape == (red.full.n_joints, 3) and np.all(np.isfinite(e.joints))
    # enough budget: proved, the exhaustive minimum
    e = search.discrete_embed(g, red, params=dataclasses.replace(PARAMS_SMALL, exact_seed_beam=1))
    assert e.report["optimal"] is True and e.penalty == pytest.approx(best, rel=1e-12, abs=1e-15)
    assert e.report["stopped_by"] == "proved"
    # no incumbent when the budget ends: wider beams still give an embedding, flagged not proved
    e = search.discrete_embed(
        g, red, params=dataclasses.replace(PARAMS_SMALL, exact_seed_beam=0, exact_time_limit=1e-12)
    )
    assert e.report["optimal"] is False and str(e.report["fallback"]).startswith("beam")
    assert e.penalty >= best - 1e-12 and e.report["lower_bound"] <= best + 1e-12
    assert e.report["stopped_by"] == "time"
    # ... and without the fallback the error says which budget to raise
    for kw, knob in ((dict(exact_time_limit=1e-12), "exact_time_limit"),
                     (dict(pop_batch=1, exact_max_expansions=1), "exact_max_expansions")):
        with pytest.raises(EmbeddingError, match=f"raise {knob}"):
            search.discrete_embed(g, red, params=dataclasses.replace(PARAMS_SMALL, exact_seed_beam=0, **kw),
                                  fallback=False)
    # a beam alone is no exact search: nothing stopped it
    assert search.discrete_embed(g, red, beam_width=1, params=PARAMS_SMALL).report["stopped_by"] is None


class JumpingClock:
    """``time`` stand-in for rigjax.search: each ``perf_counter`` call is a day and more later
    (past the largest ``exact_time_limit`` allowed), as on a machine loaded beyond reason."""

    def __init__(self):
        self.now, self.calls = 0.0, 0

    def perf_counter(self):
        self.now += 1e5
        self.calls += 1
        return self.now

    process_time = staticmethod(time.process_time)


def search_outcome(e):
    r = e.report
    return (e.sites.tolist(), e.penalty, r["optimal"], r["stopped_by"], r["lower_bound"], r["expanded"],
            r["fallback"])


@pytest.mark.parametrize("seed", [0, 2])
def test_default_budget_does_not_depend_on_the_clock(seed, monkeypatch):
    """With the packaged defaults the exact search stops on expansions only: a clock running a day
    per reading changes neither the embedding nor ``optimal`` nor what stopped the search. Only an
    explicit ``exact_time_limit`` > 0 makes time count, and the report says so."""
    g, red = small_problem(seed)
    best, *_ = exhaustive(g, red, search.candidate_sites(g, red, PARAMS_SMALL))
    assert EMB.exact_time_limit == 0  # the packaged default: no time limit
    cases = {
        "default": PARAMS_SMALL,
        "seed1": emb_params(fat_count=6, exact_seed_beam=1),  # the branch and bound does the work
        "cut": emb_params(fat_count=6, exact_seed_beam=1, pop_batch=1, exact_max_expansions=3),
        "cut, no seed": emb_params(fat_count=6, exact_seed_beam=0, pop_batch=1, exact_max_expansions=2),
    }
    quiet = {k: search.discrete_embed(g, red, params=p) for k, p in cases.items()}
    assert quiet["seed1"].report["exact_expanded"] > 0 and quiet["seed1"].report["stopped_by"] == "proved"
    assert quiet["seed1"].penalty == pytest.approx(best, rel=1e-12, abs=1e-15)
    assert quiet["cut"].report["stopped_by"] == "expansions" and quiet["cut"].report["optimal"] is False
    assert quiet["cut, no seed"].report["stopped_by"] == "expansions"
    clock = JumpingClock()
    monkeypatch.setattr(search, "time", clock)
    for k, p in cases.items():
        assert search_outcome(search.discrete_embed(g, red, params=p)) == search_outcome(quiet[k]), k
    assert clock.calls > 0  # the clock was read (for the statistics), and decided nothing
    # the same clock with a time limit (any allowed value): the search stops on time, not proved
    e = search.discrete_embed(g, red, params=dataclasses.replace(cases["seed1"], exact_time_limit=86400.0))
    assert e.report["stopped_by"] == "time" and e.report["optimal"] is False
    assert e.report["lower_bound"] <= best + 1e-12 and e.penalty >= best - 1e-12


def test_exact_time_limit_zero_means_none_and_is_validated():
    assert options_from_dict({"embedding": {"exact_time_limit": 0}}).embedding.exact_time_limit == 0
    assert options_from_dict({"embedding": {"exact_time_limit": 2.5}}).embedding.exact_time_limit == 2.5
    with pytest.raises(ConfigError, match="exact_time_limit"):
        options_from_dict({"embedding": {"exact_time_limit": -1}})


def test_embedding_params_change_the_result():
    """The parameter object is what the search uses: candidates (fat_count), the budget, the
    rejection value and the play factor of DistPF."""
    g, red = small_problem(0)
    default = search.discrete_embed(g, red, params=PARAMS_SMALL)
    cands6 = search.candidate_sites(g, red, PARAMS_SMALL)
    cands3 = search.candidate_sites(g, red, dataclasses.replace(PARAMS_SMALL, fat_count=3))
    fat = [c for c in range(red.n_joints) if red.c_fat[c]]
    assert fat and all(len(cands3[c]) == 3 < len(cands6[c]) for c in fat)
    with pytest.raises(EmbeddingError):
        search.discrete_embed(g, red, params=dataclasses.replace(PARAMS_SMALL, budget=default.penalty * 0.99))
    # a rejected joint costs reject_value, whatever it is; the others are unchanged
    wrong = default.sites.copy()
    wrong[1:] = wrong[0]  # every joint on the root's sphere: zero-length bones

    def per_joint(params):
        return search._score_sites(search._Problem(g, red, params=params, cands=()), wrong)[2]

    p2, p5 = per_joint(PARAMS_SMALL), per_joint(dataclasses.replace(PARAMS_SMALL, reject_value=5.0))
    rejected = p2 == 2.0
    assert rejected.any()
    np.testing.assert_array_equal(p5[rejected], 5.0)
    np.testing.assert_array_equal(p5[~rejected], p2[~rejected])
    t0, b0 = search.score_embedding(g, red, default.sites, params=PARAMS_SMALL)
    t1, b1 = search.score_embedding(g, red, default.sites, params=dataclasses.replace(PARAMS_SMALL,
                                                                                      dist_play_factor=0.0))
    assert b1[0] >= b0[0] and (b1[0] > b0[0] or b0[0] == 0)


def test_best_embeddings_wide_beam_is_the_exhaustive_k_best():
    g, red = small_problem(1)
    cands = search.candidate_sites(g, red, PARAMS_SMALL)
    best, _, feasible, _, _ = exhaustive(g, red, cands)
    k = 5
    out = search.best_embeddings(g, red, k, beam_width=10**6, params=PARAMS_SMALL)
    np.testing.assert_allclose([p for _, p in out], np.sort(feasible)[:k], rtol=1e-12)
    for sites, pen in out:
        assert search.score_embedding(g, red, sites)[0] == pytest.approx(pen, rel=1e-12)
    narrow = search.best_embeddings(g, red, k, params=PARAMS_SMALL)
    assert narrow[0][1] == pytest.approx(best, rel=1e-12)
    assert [p for _, p in narrow] == sorted(p for _, p in narrow)


def test_exact_search_on_random_graphs_agrees_on_failure_and_success():
    red = tiny_skeleton()
    outcomes = set()
    for seed in range(6):
        g = random_graph(np.random.default_rng(100 + seed), 9, extra=0.8)
        params = emb_params(fat_count=5)
        cands = search.candidate_sites(g, red, params)
        if any(len(c) == 0 for c in cands):
            continue
        best, args, *_ = exhaustive(g, red, cands)
        if best is None:
            with pytest.raises(EmbeddingError) as ei:
                search.discrete_embed(g, red, beam_width=0, params=params)
            assert ei.value.joint in red.full.names and isinstance(ei.value.best_penalty, float)
            outcomes.add("none")
        else:
            e = search.discrete_embed(g, red, beam_width=0, params=params)
            assert e.penalty == pytest.approx(best, rel=1e-12, abs=1e-15)
            outcomes.add("found")
    assert outcomes  # at least one graph was checked


@pytest.mark.parametrize("seed", [0, 1])
def test_heuristic_is_admissible(seed):
    """h(partial) <= the cheapest feasible completion's remaining cost, over every prefix."""
    g, red = small_problem(seed)
    pb = search._Problem(g, red, params=PARAMS_SMALL)
    pb.build_table()
    best, _, _, assign, per = exhaustive(g, red, pb.cands)
    C = red.n_joints
    feasible = np.all(per < 2, axis=1) & (per.sum(axis=1) < 1)
    roots, _, f_root = pb.roots()
    h_root = dict(zip(roots[:, 0].tolist(), f_root.tolist()))
    # The exact search's subtree bound: admissible too, and never below the single-joint one.
    troots, _, tf_root, ft_root = pb.roots(tree=True)
    ht_root = dict(zip(troots[:, 0].tolist(), ft_root.tolist()))
    assert all(ht_root[r] >= h_root[r] - 1e-12 for r in ht_root)
    # tighter somewhere (at the root: the feet's bound follows the hips' site), else nothing new
    tighter = sum(ht_root[r] > h_root[r] + 1e-9 for r in ht_root)
    checked = 0
    for a, pj in zip(assign[feasible], per[feasible]):
        assert h_root[int(a[0])] <= pj.sum() + 1e-12  # only the root placed
        assert ht_root[int(a[0])] <= pj.sum() + 1e-12
        for m in range(1, C - 1):  # joints 0..m placed
            k = list(pb.cands[m]).index(a[m])
            h = pb.h_after(m, a[None, :])[0, k]
            ht = pb.h_after(m, a[None, :], tree=True)[0, k]
            assert h <= pj[m:].sum() + 1e-12  # joints m+1 .. C-1
            assert h - 1e-12 <= ht <= pj[m:].sum() + 1e-12
            tighter += ht > h + 1e-9
            checked += 1
    assert checked > 0 and best is not None
    assert tighter > 0


@pytest.mark.parametrize("name", ["quadruped", "horse", "centaur"])
def test_other_builtin_skeletons_embed_into_their_own_stick_figure(name):
    red = reduce_skeleton(load_skeleton(name))
    g = stick_graph(np.random.default_rng(4), red, per_bone=2, jitter=0.005, extra=0)
    e = search.discrete_embed(g, red, beam_width=16)
    exact = search.discrete_embed(g, red)
    assert e.joints.shape == (red.full.n_joints, 3) and e.penalty < 1
    assert exact.penalty <= e.penalty + 1e-12 and exact.report["optimal"] is True
    assert search.score_embedding(g, red, exact.sites)[0] == pytest.approx(exact.penalty, rel=1e-12)


# ----------------------------------------------------------------------------------------------
# Hints and failures


def test_hints_restrict_candidates_and_pin_the_joint():
    g, sites, *_ = reference("test")
    lh = HUMAN.f_to_c[HUMAN.full.index("lhand")]
    target = g.centres[sites[lh]] + 1e-4
    cands = search.candidate_sites(g, HUMAN, hints={"lhand": tuple(target)})
    np.testing.assert_array_equal(cands[lh], [sites[lh]])
    # A different, reachable sphere next to the original's hand: the joint goes there.
    other = [int(o) for o in g.neighbours[sites[lh]] if search.limb_vertices(g)[o]] or list(
        g.neighbours[sites[lh]]
    )
    e = search.discrete_embed(g, HUMAN, hints={"lhand": tuple(g.centres[other[0]])})
    assert e.sites[lh] == other[0]
    # A radius: every sphere within it is a candidate.
    r = 0.05
    cands = search.candidate_sites(g, HUMAN, hints={"lhand": (tuple(target), r)})
    inside = np.flatnonzero(np.linalg.norm(g.centres - target, axis=1) <= r)
    np.testing.assert_array_equal(np.sort(cands[lh]), inside)
    e = search.discrete_embed(g, HUMAN, hints={"lhand": (tuple(target), r)})
    assert e.sites[lh] in inside


def test_hint_errors():
    g, *_ = reference("test")
    with pytest.raises(SkeletonError, match="removed"):
        search.candidate_sites(g, HUMAN, hints={"lknee": (0.5, 0.5, 0.5)})
    with pytest.raises(SkeletonError, match="no joint named"):
        search.candidate_sites(g, HUMAN, hints={"tail": (0.5, 0.5, 0.5)})
    with pytest.raises(EmbeddingError, match="hint"):
        search.candidate_sites(g, HUMAN, hints={"lhand": "left"})


def test_failure_names_the_joint():
    g, sites, *_ = reference("test")
    # Pin the shoulders to the original's sphere and the left hand to the sphere most opposite to
    # the template's arm direction: the parent direction test rejects it (dot < 0), so nothing
    # fits; the error names lhand.
    lh = HUMAN.f_to_c[HUMAN.full.index("lhand")]
    t = HUMAN.c_positions[lh] - HUMAN.c_positions[0]
    v = g.centres - g.centres[sites[0]]
    cos = v @ t / np.maximum(np.linalg.norm(v, axis=1) * np.linalg.norm(t), 1e-30)
    far = int(np.argmin(cos))
    assert cos[far] < 0
    with pytest.raises(EmbeddingError) as ei:
        search.discrete_embed(
            g, HUMAN, hints={"shoulders": tuple(g.centres[sites[0]]), "lhand": tuple(g.centres[far])}
        )
    assert ei.value.joint == "lhand" and isinstance(ei.value.best_penalty, float)
    assert "lhand" in str(ei.value)
    # A graph far too small for the skeleton.
    tiny = graph_from_edges(np.array([[0.5, 0.5, 0.5], [0.5, 0.52, 0.5]]), np.array([0.01, 0.01]), [(0, 1)])
    with pytest.raises(EmbeddingError) as ei:
        search.discrete_embed(tiny, HUMAN)
    assert ei.value.joint in HUMAN.full.names


# ----------------------------------------------------------------------------------------------
# The dev reference meshes (the original's graphs): same embedding as the original


def check_reference(name, beam_width=None):
    g, sites, joints, _, _, residual = reference(name)
    e = search.discrete_embed(g, HUMAN, beam_width=beam_width)
    d = np.linalg.norm(e.joints - joints, axis=1)
    assert np.median(d) <= 0.02
    full = HUMAN.full
    for a, b in ((i, s) for i, s in enumerate(full.symmetric) if s >= 0):  # left/right not swapped
        assert np.linalg.norm(e.joints[a] - joints[a]) < np.linalg.norm(
            e.joints[a] - joints[b]
        ) or np.allclose(joints[a], joints[b])
    assert e.penalty == pytest.approx(residual, rel=1e-5)
    assert e.penalty == pytest.approx(float(W @ e.basis), rel=1e-12)
    return e, sites


@pytest.mark.parametrize("name", ["test", "Model1", "Model7"])
def test_reference_mesh_beam16(name):
    e, sites = check_reference(name, beam_width=16)
    np.testing.assert_array_equal(e.sites, sites)
    assert e.report["beam_width"] == 16


def test_reference_mesh_default_is_the_proved_optimum():
    e, sites = check_reference("Model7")
    np.testing.assert_array_equal(e.sites, sites)
    assert e.report["beam_width"] == 0 and e.report["optimal"] is True


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cheb", "Model2", "Model3", "Model4", "Model5", "Model6", "Model8"])
def test_reference_mesh_slow(name):
    e, sites = check_reference(name, beam_width=16)
    np.testing.assert_array_equal(e.sites, sites)
    e0, _ = check_reference(name)
    np.testing.assert_array_equal(e0.sites, e.sites)
    assert e0.report["optimal"] is True


def test_loss_augmented_beam_steers_to_the_augmented_embedding():
    """A large bonus on one runner-up's sites makes the augmented beam return it; zero changes nothing."""
    g = reference("test")[0]
    red = HUMAN
    plain = search.best_embeddings(g, red, k=8)
    assert len(plain) > 1
    zero = search.best_embeddings(g, red, k=8, augment=np.zeros((red.n_joints, g.n)))
    assert [tuple(s) for s, _ in zero] == [tuple(s) for s, _ in plain]
    alt = plain[-1][0]
    aug = np.zeros((red.n_joints, g.n))
    aug[np.arange(red.n_joints), alt] = 10.0
    steered = search.best_embeddings(g, red, k=8, augment=aug)
    np.testing.assert_array_equal(steered[0][0], alt)
    assert steered[0][1] == pytest.approx(plain[-1][1])  # the real penalty is reported
    with pytest.raises(ValueError, match="beam_width > 0"):
        search.discrete_embed(g, red, beam_width=0, augment=aug)


@pytest.mark.parametrize("seed", [0, 1])
def test_wanted_searches_only_below_it(seed):
    """``wanted``: the exact search looks only for totals below it; none below the optimum."""
    g, red = small_problem(seed)
    best, *_ = exhaustive(g, red, search.candidate_sites(g, red, PARAMS_SMALL))
    free = dataclasses.replace(PARAMS_SMALL, exact_seed_beam=0)  # no seed beam: the bound alone
    e = search.discrete_embed(g, red, beam_width=0, params=free, wanted=best * 1.001 + 1e-9)
    assert e.penalty == pytest.approx(best, rel=1e-12) and e.report["optimal"] is True
    with pytest.raises(EmbeddingError):
        search.discrete_embed(g, red, beam_width=0, params=free, wanted=best * 0.999, fallback=False)
    pb = search.prepare_search(g, red, beam_width=0, params=free)
    assert pb.lower_bound <= best + 1e-12
    again = search.discrete_embed(g, red, beam_width=0, params=free, problem=pb)  # the table reused
    np.testing.assert_array_equal(again.sites, e.sites)
