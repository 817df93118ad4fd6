"""The nine discrete penalties: hand-computed tiny cases, a scalar reference implementation written
from the notes (graph.path walks, Euclidean arc lengths), the search's fast path against the public
kernel, compile caching, and the original's residual penalties on its own embeddings."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import require_shared

from rigjax import penalties as P
from rigjax import search
from rigjax.geometry import next_pow2
from rigjax.graph import graph_from_edges
from rigjax.skeleton import load_skeleton, reduce_skeleton, skeleton_from_dict

W = P.default_weights()
NOMATCH = 1e10


def tiny_skeleton():
    """root s (fat) -> h via b (removed) ; h -> lf via lk, h -> rf via rk (feet, symmetric); s -> hd."""
    data = {
        "name": "tiny",
        "scale": 1.0,
        "joints": [
            {"name": "s", "position": [0, 0.5, 0]},
            {"name": "b", "position": [0, 0.25, 0], "parent": "s"},
            {"name": "h", "position": [0, 0, 0], "parent": "b"},
            {"name": "lk", "position": [-0.1, -0.3, 0], "parent": "h"},
            {"name": "lf", "position": [-0.1, -0.6, 0], "parent": "lk"},
            {"name": "rk", "position": [0.1, -0.3, 0], "parent": "h"},
            {"name": "rf", "position": [0.1, -0.6, 0], "parent": "rk"},
            {"name": "hd", "position": [0, 0.8, 0], "parent": "s"},
        ],
        "symmetric": [["lk", "rk"], ["lf", "rf"]],
        "feet": ["lf", "rf"],
        "fat": ["s", "h"],
    }
    return reduce_skeleton(skeleton_from_dict(data, "tiny"))


def run_kernel(graph, red, joint, match, cand, weights=W, dynamic=True):
    ga, sa, pp = P.graph_arrays(graph), P.skel_arrays(red), P.penalty_params()
    total, basis = P.score_candidates(
        ga,
        sa,
        pp,
        jnp.asarray(weights),
        jnp.asarray(np.asarray(joint, np.int32)),
        jnp.asarray(np.asarray(match, np.int32)),
        jnp.asarray(np.asarray(cand, np.int32)),
        dynamic=dynamic,
    )
    return np.asarray(total), np.asarray(basis)


def one(graph, red, j, match, n, **kw):
    """(total, basis (9,)) of placing reduced joint j at sphere n in the partial embedding match."""
    total, basis = run_kernel(graph, red, [j], [match], [[n]], **kw)
    return float(total[0, 0]), basis[0, 0]


def line_graph(points, radii, edges=None):
    points = np.asarray(points, float)
    if edges is None:
        edges = [(i, i + 1) for i in range(len(points) - 1)]
    return graph_from_edges(points, np.asarray(radii, float), edges)


# ----------------------------------------------------------------------------------------------
# Hand-computed cases, one penalty at a time (tiny skeleton: reduced joints s, h, lf, rf, hd)


def test_tiny_skeleton_reduction():
    red = tiny_skeleton()
    names = [red.full.names[f] for f in red.c_to_f]
    assert names == ["s", "h", "lf", "rf", "hd"]
    assert red.c_parent == (-1, 0, 1, 1, 0)
    assert red.c_sym == (-1, -1, -1, 2, -1)
    assert red.is_leaf == (False, False, True, True, True)


def test_dist_penalty_by_hand():
    red = tiny_skeleton()  # chain s -> h has length 0.5
    g = line_graph([[0, 0.5, 0], [0, 0.4, 0], [0, 0.3, 0]], [0.01, 0.01, 0.01])
    # h at sphere 1: path 0.1, play 0.7 * 0.02 = 0.014, ratio 0.5 / 0.114 -> ramp 0->3 on [0.5, 2].
    ratio = 0.5 / 0.114
    assert ratio > 2  # path + play shorter than half the bone: hard rejection
    total, basis = one(g, red, 1, [0, -1, -1, -1, -1], 1)
    assert basis[0] == NOMATCH and total == 2.0
    # h at sphere 2: path 0.2 + 0.014, ratio 0.5 / 0.214.
    total, basis = one(g, red, 1, [0, -1, -1, -1, -1], 2)
    r = 0.5 / 0.214
    assert r > 2 and basis[0] == NOMATCH
    g2 = line_graph([[0, 0.5, 0], [0, 0.2, 0], [0, -0.6, 0]], [0.01, 0.01, 0.01])
    total, basis = one(g2, red, 1, [0, -1, -1, -1, -1], 1)  # path 0.3
    r = 0.5 / 0.314
    assert basis[0] == pytest.approx((3 * (r - 0.5) / 1.5) ** 3, rel=1e-12)
    total, basis = one(g2, red, 1, [0, -1, -1, -1, -1], 2)  # path 1.1: ratio < 0.5 -> 0
    assert basis[0] == 0.0


def test_global_dot_parent_and_sibling_by_hand():
    red = tiny_skeleton()
    # s at the origin-ish; candidates for h (template direction -y from s).
    pts = [[0, 0, 0], [0, -0.5, 0], [0.5, 0, 0], [0, 0.5, 0], [0.3, -0.4, 0]]
    g = line_graph(pts, [0.01] * 5, [(0, 1), (0, 2), (0, 3), (0, 4)])
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 1)  # aligned: dot = 1
    assert b[1] == 0.0
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 2)  # perpendicular: dot = 0
    assert b[1] == pytest.approx(0.5 * (16 - 0.1))
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 3)  # opposite: dot = -1 < 0
    assert b[1] == NOMATCH
    c = 0.8  # (0.3, -0.4) against -y
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 4)
    assert b[1] == pytest.approx(0.5 * max(0.0, (4 * (1 - c)) ** 2 - 0.1))
    # Sibling: hd (child of s) with h matched at sphere 1. Template hd - h = (0, 0.8, 0);
    # parent part hd - s = (0, 0.3, 0). hd at sphere 2 (0.5, 0, 0): parent dot 0 -> 7.95;
    # sibling vector (0.5, 0.5, 0) vs +y: dot 1/sqrt2 -> 0.5 * max(0, (2 (1 - c))^2 - 0.5) = 0.
    _, b = one(g, red, 4, [0, 1, -1, -1, -1], 2)
    cs = 1 / math.sqrt(2)
    assert b[1] == pytest.approx(0.5 * (16 - 0.1) + 0.5 * max(0.0, (2 * (1 - cs)) ** 2 - 0.5))
    # A sibling pointing against the template by more than 120 degrees is a hard rejection,
    # but only when the sibling is matched (dynamic terms).
    g3 = line_graph([[0, 0, 0], [0, 0.5, 0], [0, 0.2, 0]], [0.01] * 3, [(0, 1), (0, 2)])
    _, b = one(g3, red, 4, [0, 1, -1, -1, -1], 2)  # hd below h: sibling vector -y vs +y
    assert b[1] == NOMATCH
    _, b = one(g3, red, 4, [0, -1, -1, -1, -1], 2)
    assert b[1] == 0.0


def test_sym_penalty_by_hand():
    red = tiny_skeleton()
    # h at 0; lf path length 0.6 (sphere 1), rf candidates at path 0.3 (sphere 2) and 0.6 (sphere 3).
    pts = [[0, 0, 0], [-0.1, -0.6, 0], [0.1, -0.3, 0], [0.1, -0.6, 0], [0, 0.5, 0]]
    r = [0.02, 0.01, 0.01, 0.01, 0.02]
    g = graph_from_edges(np.asarray(pts, float), np.asarray(r), [(0, 1), (0, 2), (0, 3), (0, 4)])
    d1 = np.linalg.norm(np.subtract(pts[1], pts[0]))
    for n in (2, 3):
        d2 = np.linalg.norm(np.subtract(pts[n], pts[0]))
        play = 0.7 * (0.02 + 0.01)
        noc = min(2.0, max(d2 / d1, d1 / d2))
        ratio = max(d1 / (d2 + play), d2 / (d1 + play))
        expect = max(0.0, (0.2 * noc + 0.8 * ratio) ** 3 - 1.2)
        _, b = one(g, red, 3, [4, 0, 1, -1, -1], n)
        assert b[2] == pytest.approx(expect, rel=1e-12)
        _, b = one(g, red, 3, [4, 0, -1, -1, -1], n)  # partner not matched: no term
        assert b[2] == 0.0
    assert expect == 0.0  # equal lengths cost nothing (q^3 < 1.2)


def test_double_penalty_by_hand():
    red = tiny_skeleton()
    # Chain 0 (h) - 1 - 2 - 3 - 4 going down; lf matched at 3 (path 0,1,2,3 taken).
    pts = [[0, 0, 0], [0, -0.2, 0], [0, -0.4, 0], [0, -0.6, 0], [0, -0.8, 0]]
    g = line_graph(pts, [0.05, 0.05, 0.05, 0.05, 0.05])
    # rf at 4: path 4,3,2,1,(0 excluded); taken at positions 1,2,3 -> 0.5/4 + 0.5/9 + 0.5/16.
    _, b = one(g, red, 3, [0, 0, 3, -1, -1], 4)
    assert b[3] == pytest.approx(0.5 + 0.5 / 4 + 0.5 / 9 + 0.5 / 16)
    # rf at 3 (the same sphere as lf): position 0 taken too.
    _, b = one(g, red, 3, [0, 0, 3, -1, -1], 3)
    assert b[3] == pytest.approx(0.5 + 0.5 + 0.5 / 4 + 0.5 / 9)
    # Nothing taken on the path (lf unmatched): 0.
    _, b = one(g, red, 3, [0, 0, -1, -1, -1], 4)
    assert b[3] == 0.0
    # Reusing a thin taken sphere is a hard rejection.
    g_thin = line_graph(pts, [0.05, 0.05, 0.015, 0.05, 0.05])
    total, b = one(g_thin, red, 3, [0, 0, 3, -1, -1], 4)
    assert b[3] == NOMATCH and total == 2.0


def test_foot_dup_penalties_by_hand():
    red = tiny_skeleton()
    pts = [[0, 0, 0], [0, -0.5, 0], [0, -0.7, 0.1], [0.3, -0.9, 0]]
    g = line_graph(pts, [0.02] * 4, [(0, 1), (1, 2), (0, 3)])
    _, b = one(g, red, 2, [0, 0, -1, -1, -1], 1)  # lf: height above the lowest centre
    assert b[4] == pytest.approx(-0.5 - (-0.9))
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 1)  # h is no foot
    assert b[4] == 0.0
    _, b = one(g, red, 2, [0, 0, -1, -1, -1], 0)  # lf on h's sphere: zero-length bone
    assert b[5] == 1.0 and b[6] == 0.0  # DupPF 1, DotPF 0 (no penalty on the same sphere)
    _, b = one(g, red, 2, [0, 0, -1, -1, -1], 3)
    assert b[5] == 0.0


def test_dot_penalty_by_hand():
    red = tiny_skeleton()
    # hd: one bone, template (0, 0.3, 0) from s. Candidates: straight up and sideways.
    pts = [[0, 0, 0], [0, 0.3, 0], [0.3, 0, 0], [-0.2, -0.2, 0]]
    g = line_graph(pts, [0.02] * 4, [(0, 1), (0, 2), (0, 3)])
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 1)
    assert b[6] == pytest.approx(0.0, abs=1e-15)
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 2)  # c = 0: 50 |t|^2 (1 * 1)^2
    assert b[6] == pytest.approx(50 * 0.09)
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 3)  # c = -1/sqrt2 < -0.5: ramp 6
    c = -1 / math.sqrt(2)
    assert b[6] == pytest.approx(50 * 0.09 * ((1 - c) * 6) ** 2)
    # h: two sub-bones (b at fraction 0.5) along a bent path 0 -> 4 -> 5: first half straight
    # down, second half sideways.
    pts = [[0, 0.5, 0], [0, 0.25, 0], [0.25, 0.25, 0]]
    g = line_graph(pts, [0.02] * 3)
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 2)
    # template sub-bones (0, -0.25, 0) twice; embedded: (0, -0.25, 0) and (0.25, 0, 0) -> c = 0.
    assert b[6] == pytest.approx(50 * 0.0625 * 1.0)


def test_extrem_penalty_by_hand():
    red = tiny_skeleton()
    # hd (leaf) at sphere 1 on a line that goes on to sphere 2 (as thick): the limb could
    # continue -> 1. At sphere 2 (the end) -> 0. A thin continuation (r_n > 2 r_o) does not count.
    pts = [[0, 0, 0], [0, 0.3, 0], [0, 0.5, 0]]
    g = line_graph(pts, [0.03, 0.02, 0.02])
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 1)
    assert b[7] == 1.0
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 2)
    assert b[7] == 0.0
    g_thin = line_graph(pts, [0.03, 0.02, 0.009])
    _, b = one(g_thin, red, 4, [0, -1, -1, -1, -1], 1)
    assert b[7] == 0.0
    _, b = one(g, red, 1, [0, -1, -1, -1, -1], 1)  # h is no leaf
    assert b[7] == 0.0


def test_disjoint_penalty_by_hand():
    red = tiny_skeleton()
    # s at 0, h at 1 far below; hd candidate at sphere 3 close to h (but s is hd's parent and
    # the LCA of hd and h is s): (g(n,s) + g(s,h) + r) / (g(n,h) + r) > 2 -> 1.
    pts = [[0, 0, 0], [0, -1.0, 0], [0, 1, 0], [0.05, -0.95, 0]]
    r = [0.01] * 4
    g = graph_from_edges(np.asarray(pts, float), np.asarray(r), [(0, 1), (0, 2), (1, 3), (0, 3)])
    _, b = one(g, red, 4, [0, 1, -1, -1, -1], 3)
    num = g.dist[3, 0] + g.dist[0, 1] + 0.02
    den = g.dist[3, 1] + 0.02
    assert num / den > 2 and b[8] == 1.0
    _, b = one(g, red, 4, [0, 1, -1, -1, -1], 2)  # far from h: no penalty
    assert b[8] == 0.0
    _, b = one(g, red, 4, [0, -1, -1, -1, -1], 3)  # h not matched
    assert b[8] == 0.0


def test_rejection_rules_and_root():
    red = tiny_skeleton()
    pts = [[0, 0, 0], [0.5, 0, 0], [0, -0.5, 0]]
    g = line_graph(pts, [0.01] * 3, [(0, 1), (0, 2)])
    # h perpendicular to the template: GlobalDot basis 7.95; with weight 0.023 fine, with
    # weight 0.2 the weighted term 1.59 > 1 rejects the candidate (total 2).
    t, b = one(g, red, 1, [0, -1, -1, -1, -1], 1)
    assert t == pytest.approx(float(np.dot(W, b)))
    w2 = W.copy()
    w2[1] = 0.2
    t2, b2 = one(g, red, 1, [0, -1, -1, -1, -1], 1, weights=w2)
    assert t2 == 2.0 and np.allclose(b2, b)
    # A hard rejection rejects even with a zero weight.
    w0 = W.copy()
    w0[0] = 0.0
    g_short = line_graph([[0, 0, 0], [0, -0.05, 0]], [0.01, 0.01])
    t0, b0 = one(g_short, red, 1, [0, -1, -1, -1, -1], 1, weights=w0)
    assert b0[0] == NOMATCH and t0 == 2.0
    # The root costs nothing; padded candidates cost inf.
    total, basis = run_kernel(g, red, [0], [[-1] * 5], [[1, -1]])
    assert total[0, 0] == 0.0 and not basis[0, 0].any() and total[0, 1] == np.inf


# ----------------------------------------------------------------------------------------------
# A scalar reference implementation written from pinocchio-notes §1.8 (different code paths:
# graph.path walks and Euclidean arc lengths instead of predecessor walks and binary lifting).


def _ramp(x, lo, a, hi, b):
    return a + (b - a) * min(1.0, max(0.0, (x - lo) / (hi - lo)))


def _dir(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else v * 0.0


def reference_penalty(graph, red, match, j, n, weights=W):
    X, R = graph.centres, graph.radii
    par = red.c_parent
    p = par[j]
    ps = match[p]
    b = np.zeros(9)
    g = graph.dist[ps, n]
    play = 0.7 * (R[n] + R[ps])
    L = red.c_length[j]
    if not np.isfinite(g) or g + play < 0.5 * L:
        b[0] = NOMATCH
    else:
        b[0] = _ramp(L / (g + play), 0.5, 0, 2, 3) ** 3
    gd = 0.0
    for i in range(red.n_joints):
        if match[i] < 0 or not (i == p or (par[i] == p and i != j)):
            continue
        v = X[n] - X[match[i]]
        t = red.c_positions[j] - red.c_positions[i]
        if np.linalg.norm(v) == 0 or np.linalg.norm(t) == 0:
            continue
        c = float(_dir(v) @ _dir(t))
        if i == p:
            gd = NOMATCH if c < 0 else gd + 0.5 * max(0.0, (4 * (1 - c)) ** 2 - 0.1)
        else:
            gd = NOMATCH if c < -0.5 else gd + 0.5 * max(0.0, (2 * (1 - c)) ** 2 - 0.5)
        if gd >= NOMATCH:
            gd = NOMATCH
    b[1] = gd
    s = red.c_sym[j]
    if s >= 0 and match[s] >= 0 and par[s] >= 0 and match[par[s]] >= 0:
        sd = graph.dist[match[par[s]], match[s]]
        splay = 0.7 * (R[match[s]] + R[match[par[s]]])
        noc = 2.0 if (g <= 0 or sd <= 0) else min(2.0, max(g / sd, sd / g))
        ratio = max(sd / (g + play), g / (sd + splay))
        b[2] = max(0.0, (0.2 * noc + 0.8 * ratio) ** 3 - 1.2)
    taken = set()
    for i in range(1, red.n_joints):
        if match[i] >= 0 and match[par[i]] >= 0:
            taken.update(graph.path(match[par[i]], match[i]))
    if b[0] < NOMATCH:
        path = graph.path(ps, n)[::-1]  # n ... ps
        out = 0.0
        for pos, v in enumerate(path[:-1]):
            if v in taken:
                if R[v] < 0.02:
                    out = NOMATCH
                    break
                out += 0.5 / (pos + 1) ** 2
        b[3] = out if out >= NOMATCH else (out + 0.5 if out > 0 else 0.0)
    if red.c_feet[j]:
        b[4] = X[n, 1] - X[:, 1].min()
    b[5] = float(n == ps)
    if n != ps and np.isfinite(g):
        full = red.full
        fpos = full.scaled_positions
        chain = P.chain_top_down(red, j)
        path = graph.path(ps, n)
        pts = X[path]
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        acc, prev_pt, dot_sum = 0.0, X[ps], 0.0
        for k, q in enumerate(chain):
            acc += red.fraction[q]
            s_len = acc * arc[-1] if k < len(chain) - 1 else arc[-1]
            # point at arc length s_len: walk the segments
            pt = pts[-1]
            for a in range(len(path) - 1):
                if arc[a] <= s_len <= arc[a + 1]:
                    lam = (s_len - arc[a]) / (arc[a + 1] - arc[a]) if arc[a + 1] > arc[a] else 1.0
                    pt = pts[a] + lam * (pts[a + 1] - pts[a])
                    break
            if k == len(chain) - 1:
                pt = X[n]
            u = pt - prev_pt
            t = fpos[q] - fpos[full.parents[q]]
            if np.linalg.norm(u) > 0 and np.linalg.norm(t) > 0:
                c = float(_dir(u) @ _dir(t))
                dot_sum += 50 * (t @ t) * ((1 - c) * _ramp(c, -0.5, 6, 0, 1)) ** 2
            prev_pt = pt
        b[6] = dot_sum
    if red.is_leaf[j] and n != ps:
        for o in graph.neighbours[n]:
            if R[n] <= 2 * R[o]:
                d = _dir(X[n] - X[ps])
                if _dir(X[o] - X[ps]) @ d > 0.95 and _dir(X[o] - X[n]) @ d > 0.8:
                    b[7] = 1.0
                    break
    for i in range(red.n_joints):
        if match[i] < 0 or i in (j, p):
            continue
        x, y = j, i
        while x != y:
            if x > y:
                x = par[x]
            else:
                y = par[y]
        if match[x] < 0:
            continue
        rr = R[n] + R[match[i]]
        num = graph.dist[n, match[x]] + graph.dist[match[x], match[i]] + rr
        if num / (graph.dist[n, match[i]] + rr) > 2:
            b[8] += 1.0
    wb = weights * b
    total = 2.0 if (np.any(b >= NOMATCH) or np.any(wb > 1.0)) else float(wb.sum())
    return total, b


def random_graph(rng, n, extra=0.6):
    pts = rng.uniform(0.1, 0.9, (n, 3))
    pts[:, 2] = 0.5 + 0.1 * (pts[:, 2] - 0.5)  # mostly flat, like a character
    radii = rng.uniform(0.005, 0.05, n)
    edges = [(i, int(rng.integers(0, i))) for i in range(1, n)]  # a random tree
    for _ in range(int(extra * n)):
        a, b = rng.integers(0, n, 2)
        if a != b:
            edges.append((int(a), int(b)))
    return graph_from_edges(pts, radii, edges)


def stick_graph(rng, red, per_bone=3, jitter=0.01, extra=4):
    """Spheres along the template's bones (normalized units, jittered), chained along each bone,
    plus a few random short-cut edges: a graph into which the skeleton embeds."""
    full = red.full
    pos = full.scaled_positions + np.array([0.5, 0.5, 0.5])
    pts, edges, at = [pos[0]], [], {0: 0}
    for q in range(1, full.n_joints):
        a = at[full.parents[q]]
        prev = a
        for t in np.linspace(0, 1, per_bone + 1)[1:]:
            pts.append(pos[full.parents[q]] * (1 - t) + pos[q] * t + rng.normal(0, jitter, 3))
            edges.append((prev, len(pts) - 1))
            prev = len(pts) - 1
        at[q] = prev
    pts = np.asarray(pts)
    for _ in range(extra):
        a, b = rng.integers(0, len(pts), 2)
        if a != b:
            edges.append((int(a), int(b)))
    radii = rng.uniform(0.02, 0.04, len(pts))
    return graph_from_edges(pts, radii, edges)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_matches_scalar_reference_human(seed):
    rng = np.random.default_rng(seed)
    g = random_graph(rng, 24)
    red = reduce_skeleton(load_skeleton("human"))
    C = red.n_joints
    rows, joints, cands = [], [], []
    for _ in range(12):
        j = int(rng.integers(1, C))
        m = np.full(C, -1)
        m[:j] = rng.integers(0, g.n, j)  # search-like prefix
        drop = rng.random(C) < 0.2  # and some unmatched (not the parent)
        drop[red.c_parent[j]] = False
        m[drop & (np.arange(C) < j)] = -1
        m[red.c_parent[j]] = rng.integers(0, g.n)
        rows.append(m)
        joints.append(j)
        cands.append(rng.permutation(g.n)[:16])
    total, basis = run_kernel(g, red, joints, rows, cands)
    checked = 0
    for r in range(len(rows)):
        for k in range(16):
            t_ref, b_ref = reference_penalty(g, red, rows[r], joints[r], int(cands[r][k]))
            np.testing.assert_allclose(basis[r, k], b_ref, rtol=1e-9, atol=1e-12)
            assert total[r, k] == pytest.approx(t_ref, rel=1e-9, abs=1e-12)
            checked += 1
    assert checked == 192


def test_kernel_matches_scalar_reference_tiny_with_sharing():
    # Dense small graph, many shared paths and nontrivial double/disjoint/sym terms.
    rng = np.random.default_rng(7)
    g = random_graph(rng, 10, extra=0.3)
    red = tiny_skeleton()
    nonzero = np.zeros(9, bool)
    for j in range(1, red.n_joints):
        for _ in range(20):
            m = np.full(red.n_joints, -1)
            m[:j] = rng.integers(0, g.n, j)
            total, basis = run_kernel(g, red, [j], [m], [np.arange(g.n)])
            for n in range(g.n):
                t_ref, b_ref = reference_penalty(g, red, m, j, n)
                np.testing.assert_allclose(basis[0, n], b_ref, rtol=1e-9, atol=1e-12)
                assert total[0, n] == pytest.approx(t_ref, rel=1e-9, abs=1e-12)
                nonzero |= (b_ref > 0) & (b_ref < NOMATCH)
    assert nonzero.all()  # every one of the nine terms was exercised with a finite value


def test_static_kernel_is_parent_only():
    rng = np.random.default_rng(3)
    red = tiny_skeleton()
    g = stick_graph(rng, red, per_bone=1, jitter=0.02, extra=6)
    m = np.array([0, 2, 4, -1, -1])  # s, h, lf at their template spots
    full, _ = run_kernel(g, red, [3], [m], [np.arange(g.n)])
    static, sb = run_kernel(g, red, [3], [m], [np.arange(g.n)], dynamic=False)
    only_parent = np.array([-1, 2, -1, -1, -1])
    for n in range(g.n):
        _, b_ref = reference_penalty(g, red, only_parent, 3, n)
        np.testing.assert_allclose(sb[0, n], b_ref, rtol=1e-9, atol=1e-12)
    ok = full < 2  # within the cap, fewer matched joints can only lower the penalty
    assert ok.any() and np.all(static[ok] <= full[ok] + 1e-15)


def test_fast_path_equals_public_kernel():
    """static_table + score_pairs (the search's inner loop) == score_candidates."""
    rng = np.random.default_rng(11)
    g = random_graph(rng, 20)
    red = reduce_skeleton(load_skeleton("human"))
    C = red.n_joints
    ga, sa, pp, w = P.graph_arrays(g), P.skel_arrays(red), P.penalty_params(), jnp.asarray(W)
    states = np.full((8, C), -1, np.int32)
    joint = np.zeros(8, np.int32)
    for r in range(8):
        j = int(rng.integers(1, C))
        states[r, :j] = rng.integers(0, g.n, j)
        joint[r] = j
    cand = np.tile(np.arange(g.n, dtype=np.int32), (8, 1))
    total, basis = P.score_candidates(
        ga, sa, pp, w, jnp.asarray(joint), jnp.asarray(states), jnp.asarray(cand)
    )
    sidx = np.repeat(np.arange(8), g.n).astype(np.int32)
    pj = joint[sidx]
    pc = cand.ravel()
    ps = states[sidx, np.asarray(red.c_parent)[pj]]
    rest, gdp, st = P.static_table(ga, sa, pp, w, pj, ps, pc)
    tot2, dyn = P.score_pairs(ga, sa, pp, w, states, sidx, pj, pc, rest, gdp)
    np.testing.assert_allclose(np.asarray(tot2).reshape(8, g.n), np.asarray(total), rtol=1e-12, atol=1e-15)
    b2 = P.combine_basis(st, dyn).reshape(8, g.n, 9)
    np.testing.assert_allclose(b2, np.asarray(basis), rtol=1e-12, atol=1e-15)
    # and score_embedding (built on the two) equals summing score_candidates joint by joint
    sites = states[int(np.argmax(joint))].copy()
    sites[sites < 0] = 0
    t_emb, b_emb = search.score_embedding(g, red, sites)
    rows = np.arange(1, len(sites))
    match = np.where(np.arange(len(sites))[None, :] < rows[:, None], sites[None, :], -1)
    t1, b1 = P.score_candidates(
        ga, sa, pp, w, rows.astype(np.int32), match.astype(np.int32), sites[1:, None].astype(np.int32)
    )
    assert t_emb == pytest.approx(float(np.asarray(t1).sum()), rel=1e-12)
    np.testing.assert_allclose(b_emb, np.asarray(b1)[:, 0].sum(axis=0), rtol=1e-12)


def test_weights_are_an_argument_and_same_bucket_compiles_nothing():
    rng = np.random.default_rng(5)
    red = reduce_skeleton(load_skeleton("human"))
    g1, g2 = random_graph(rng, 40), random_graph(rng, 57)  # both pad to 64 spheres
    assert next_pow2(g1.n, 32) == next_pow2(g2.n, 32)
    C = red.n_joints
    m = np.full((1, C), -1)
    m[0, 0] = 0
    cand = np.arange(16)[None]
    d1 = max(len(x) for x in g1.neighbours)
    d2 = max(len(x) for x in g2.neighbours)
    assert next_pow2(d1, 16) == next_pow2(d2, 16)
    t1, _ = run_kernel(g1, red, [1], m, cand)
    size = P.kernel_cache_size()
    t1b, _ = run_kernel(g1, red, [1], m, cand, weights=W * 0.5)
    run_kernel(g2, red, [1], m, cand)
    assert P.kernel_cache_size() == size
    ok = t1[0] < 2
    np.testing.assert_allclose(t1b[0][ok], 0.5 * t1[0][ok], rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# The original's own embeddings: our penalty of its sites equals its residual.


def _reference(name):
    ref = require_shared("reference", "pinocchio")
    S = np.loadtxt(ref / f"{name}_spheres.txt")
    E = np.loadtxt(ref / f"{name}_graph_edges.txt", dtype=int)
    g = graph_from_edges(S[:, :3], S[:, 3], E)
    c = {}
    for line in open(ref / f"{name}_discrete.txt"):
        t = line.split()
        if t and t[0] == "c":
            c[int(t[1])] = int(t[2])
    residual = None
    for line in open(ref / f"{name}_log.txt"):
        if line.startswith("Found: residual"):
            residual = float(line.split("=")[1])
    return g, np.array([c[i] for i in sorted(c)]), residual


@pytest.mark.parametrize("name", ["test", "Model1", "Model7"])
def test_residual_of_reference_embedding(name):
    g, sites, residual = _reference(name)
    red = reduce_skeleton(load_skeleton("human"))
    total, basis = search.score_embedding(g, red, sites)
    assert total == pytest.approx(residual, rel=1e-5)  # the log prints 6 significant digits
    assert total == pytest.approx(float(W @ basis), rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cheb", "Model2", "Model3", "Model4", "Model5", "Model6", "Model8"])
def test_residual_of_reference_embedding_slow(name):
    test_residual_of_reference_embedding(name)


def test_device_arrays_and_kernels_are_float64_without_the_global_flag():
    rng = np.random.default_rng(9)
    red = tiny_skeleton()
    g = random_graph(rng, 20)
    with jax.enable_x64(False):
        ga, sa, pp = P.graph_arrays(g), P.skel_arrays(red), P.penalty_params()
        m = np.full((1, red.n_joints), -1, np.int32)
        m[0, 0] = 0
        cand = np.arange(8, dtype=np.int32)[None]
        total, basis = P.score_candidates(ga, sa, pp, W, np.ones(1, np.int32), m, cand)
    assert ga.centres.dtype == jnp.float64 and sa.pos.dtype == jnp.float64 and pp.nomatch.dtype == jnp.float64
    assert total.dtype == jnp.float64 and basis.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(total), run_kernel(g, red, [1], m, np.arange(8)[None])[0])
