"""The nine discrete embedding penalties of Pinocchio, batched in JAX.

Three jitted kernels share one set of term functions, each working on a flat batch of P
(partial embedding, joint, candidate sphere) triples:

- :func:`score_candidates` (public): B partial embeddings times K candidate spheres for the joint
  each row places next -> weighted totals (B, K) and the nine unweighted basis values (B, K, 9);
- :func:`static_table`: the *single-joint* terms (those depending only on the joint, its candidate
  and its parent's sphere: dist, the parent part of global_dot, foot, dup, dot, extrem), used by
  the search for its heuristic and as a prefilter;
- :func:`score_pairs`: the search's inner kernel, the remaining terms (sibling directions,
  symmetry, shared paths, disjointness) for flat pairs, combined with the single-joint part from
  the table.

Everything numeric is an argument (graph arrays, skeleton arrays, weights, constants), never a
closure, so each kernel compiles once per padded shape bucket: a second mesh whose sphere count
falls in the same bucket (:func:`rigjax.geometry.next_pow2`) compiles nothing new. The joint
being placed is a per-row array, so rows placing different joints share one call.

The forms follow the released code (``../shared/docs/pinocchio-notes.md`` §1.8), in basis order
``dist, global_dot, sym, double, foot, dup, dot, extrem, disjoint``:

- hard rejections give the basis value ``nomatch`` (1e10) and reject the candidate whatever the
  weights are;
- any single weighted term above ``cap`` (1) rejects the candidate: its total is ``reject`` (2);
- otherwise the total is ``sum(weights * basis)``.

"Matched" joints of a row are those with ``match >= 0``; the taken spheres (DoublePF) are the union
of the graph paths of every matched bone (both ends included), as Pinocchio's ``vTaken``. Paths are
walked on the shortest-path tree of the *parent* sphere (``predecessors[parent]``), i.e.
``Graph.path(parent_site, child_site)``; a chain's removed joints lie on that path at arc length
``cumulative fraction * path length`` from the parent (as :func:`rigjax.search.split_paths`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._x64 import float64
from .geometry import next_pow2
from .params import EmbeddingParams, default_options

#: Basis order (as ``configs/penalties/*.toml`` ``[discrete] names``).
BASIS_NAMES = ("dist", "global_dot", "sym", "double", "foot", "dup", "dot", "extrem", "disjoint")
#: Padded distance standing for "no path" (finite, so masked arithmetic never makes NaN).
BIG = 1e9
#: Binary-lifting levels stored at least (paths of up to 2^8 - 1 hops need no other shape; the
#: lifting loop runs only the levels a graph needs, so unused ones cost memory, not time).
LIFT_LEVELS = 8
#: Fewest padded spheres: the next power of two above twice the most spheres of a dev blob (389), so
#: 13k-vertex meshes share one shape and a new mesh compiles no kernel.
SPHERE_BUCKET = 1024
#: Path-walk steps per while-loop iteration (XLA CPU while loops cost ~10 us per iteration).
_UNROLL = 4


class GraphArrays(NamedTuple):
    """The sphere graph as padded JAX arrays (N = padded sphere count, D = padded max degree).

    centres (N, 3), radii (N,), dist (N, N) (``BIG`` when unreachable or padded), pred (N, N) int32
    (``pred[p, v]`` = predecessor of v on the path from p; p itself for p == v, unreachable or
    padded), anc (L, N, N) int16 (``anc[k][p, v]`` = the 2^k-th predecessor, saturating at p),
    levels () int32 (lifting levels this graph needs), nbr_dir (N, D, 3) unit vectors to the
    neighbours, nbr_len (N, D) their distances, nbr_big (N, D) bool (slot used); only the neighbours
    o of i with ``r_i <= 2 r_o`` are listed (the only ones ExtremPF looks at), D = their padded
    maximum count (at least 16); foot_base () (minimum y over the real sphere centres).
    """

    centres: jax.Array
    radii: jax.Array
    dist: jax.Array
    pred: jax.Array
    anc: jax.Array
    levels: jax.Array
    nbr_dir: jax.Array
    nbr_len: jax.Array
    nbr_big: jax.Array
    foot_base: jax.Array


class SkelArrays(NamedTuple):
    """The reduced skeleton as JAX arrays (C reduced joints, S = longest chain in full bones).

    parent (C,) int32 (-1 root), sym (C,) int32 (-1 none), feet, leaf (C,) bool, length (C,) chain
    length, pos (C, 3) template positions, sub_t (C, S, 3) template sub-bone vectors from the
    parent down, sub_mask (C, S) bool, cumfrac (C, S) cumulative length fractions from the parent
    (1 from the chain's last real sub-bone on), lca (C, C) int32 lowest common ancestor. Lengths
    are normalized units.
    """

    parent: jax.Array
    sym: jax.Array
    feet: jax.Array
    leaf: jax.Array
    length: jax.Array
    pos: jax.Array
    sub_t: jax.Array
    sub_mask: jax.Array
    cumfrac: jax.Array
    lca: jax.Array


class PenaltyParams(NamedTuple):
    """Scalar constants (JAX scalars, so changing them recompiles nothing)."""

    play: jax.Array  # dist_play_factor, 0.7
    double_min_radius: jax.Array  # reusing a taken sphere thinner than this is a hard rejection
    nomatch: jax.Array  # basis value of a hard rejection, 1e10
    reject: jax.Array  # total of a rejected candidate, 2
    cap: jax.Array  # a single weighted term above this rejects, 1


@float64
def penalty_params(params: EmbeddingParams | None = None) -> PenaltyParams:
    """:class:`PenaltyParams` (device scalars) of ``params`` (default: the packaged ``[embedding]``)."""
    p = default_options().embedding if params is None else params
    values = (p.dist_play_factor, p.double_min_radius, p.nomatch, p.reject_value, p.single_term_cap)
    return jax.device_put(PenaltyParams(*(np.float64(v) for v in values)))


def default_weights() -> np.ndarray:
    """(9,) the packaged discrete weights (``default_options().weights.discrete``)."""
    return np.asarray(default_options().weights.discrete, dtype=np.float64)


@float64
def graph_arrays(graph, n_pad: int | None = None, d_pad: int | None = None) -> GraphArrays:
    """Pad a :class:`rigjax.graph.Graph` to ``n_pad`` spheres (default the next power of two, at least
    :data:`SPHERE_BUCKET`)."""
    n = graph.n
    N = n_pad or next_pow2(n, SPHERE_BUCKET)
    # ExtremPF only looks at neighbours o of i with r_i <= 2 r_o: keep just those.
    E = np.asarray(graph.edges, dtype=np.int64).reshape(-1, 2)
    src = np.concatenate([E[:, 0], E[:, 1]])
    dst = np.concatenate([E[:, 1], E[:, 0]])
    keep = graph.radii[src] <= 2.0 * graph.radii[dst]
    src, dst = src[keep], dst[keep]
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    slot = np.arange(len(src)) - np.searchsorted(src, src)  # position within each adjacency list
    deg = int(slot.max()) + 1 if len(slot) else 0
    D = d_pad or next_pow2(deg, 16)
    if N < n or D < deg:
        raise ValueError(f"padding ({N}, {D}) smaller than the graph ({n} spheres, degree {deg})")
    centres = np.zeros((N, 3))
    centres[:n] = graph.centres
    radii = np.zeros(N)
    radii[:n] = graph.radii
    dist, pred, anc, levels = _path_arrays(graph, N)
    vec = graph.centres[dst] - graph.centres[src]
    ln = np.linalg.norm(vec, axis=1)
    nbr_dir = np.zeros((N, D, 3))
    nbr_len = np.zeros((N, D))
    nbr_big = np.zeros((N, D), dtype=bool)
    nbr_dir[src, slot] = vec / np.where(ln > 0, ln, 1.0)[:, None]
    nbr_len[src, slot] = ln
    nbr_big[src, slot] = True
    foot_base = float(graph.centres[:, 1].min()) if n else 0.0
    arrays = GraphArrays(
        centres, radii, dist, pred, anc, levels, nbr_dir, nbr_len, nbr_big, np.float64(foot_base)
    )
    return jax.device_put(arrays)


#: The last graph's padded path arrays on the device, keyed by the identity of the graph's
#: ``dist``/``predecessors`` (kept referenced): the orientation search and the frame check rotate one
#: graph many times (``dataclasses.replace`` of the centres only), and at ``SPHERE_BUCKET`` padding
#: rebuilding these (N, N) arrays costs ~60 ms a frame.
_PATHS: list[tuple] = []


def _path_arrays(graph, N: int):
    """(dist (N, N), pred (N, N) int32, anc (L, N, N) int16, levels () int32) of ``graph`` padded to N."""
    for d, p, n_pad, arrays in _PATHS:
        if d is graph.dist and p is graph.predecessors and n_pad == N:
            return arrays
    n = graph.n
    dist = np.full((N, N), BIG)
    dist[:n, :n] = np.where(np.isfinite(graph.dist), graph.dist, BIG)
    pred = np.tile(np.arange(N, dtype=np.int32)[:, None], (1, N))  # pred[p, v] = p by default
    ok = (graph.predecessors >= 0) & np.isfinite(graph.dist)
    pn = np.where(ok, graph.predecessors, np.arange(n)[:, None]).astype(np.int32)
    pred[:n, :n] = pn
    # Binary lifting (int16: N <= 32768) on the real n x n block, only as many levels as the longest
    # path needs (the fewest k with every path at most 2^k - 1 hops); at least LIFT_LEVELS levels are
    # stored so that the shape, hence the compiled kernels, rarely changes; unused levels saturate.
    rows = np.arange(n, dtype=np.int32)[:, None]
    cur, x, used = pn, np.broadcast_to(np.arange(n, dtype=np.int32), (n, n)), []
    while not np.array_equal(x, np.broadcast_to(rows, (n, n))):
        used.append(cur)
        x = np.take_along_axis(cur, x, axis=1)
        cur = np.take_along_axis(cur, cur, axis=1)
    levels = max(1, len(used))
    anc = np.empty((max(LIFT_LEVELS, levels), N, N), dtype=np.int16)
    anc[:] = np.arange(N, dtype=np.int16)[:, None]  # saturated: every ancestor is the row's root
    for k, a in enumerate(used):
        anc[k, :n, :n] = a
    arrays = jax.device_put((dist, pred, anc, np.int32(levels)))
    _PATHS[:] = [(graph.dist, graph.predecessors, N, arrays)]  # one: ~30 MB at N = 1024
    return arrays


def chain_top_down(reduced, c: int) -> tuple[int, ...]:
    """Full joints of reduced joint ``c``'s chain from the parent's side down to ``c`` itself."""
    return tuple(reversed(reduced.chains[c]))


def skel_arrays_host(reduced, s_pad: int | None = None) -> SkelArrays:
    """:class:`SkelArrays` of numpy arrays of a :class:`rigjax.skeleton.ReducedSkeleton` (chains
    padded to ``s_pad``); :func:`skel_arrays` puts them on the device."""
    C = reduced.n_joints
    full = reduced.full
    fpos = full.scaled_positions
    S = s_pad or max(1, max(len(ch) for ch in reduced.chains))
    sub_t = np.zeros((C, S, 3))
    sub_mask = np.zeros((C, S), dtype=bool)
    cumfrac = np.ones((C, S))
    for c in range(1, C):
        chain = chain_top_down(reduced, c)
        acc = 0.0
        for k, q in enumerate(chain):
            sub_t[c, k] = fpos[q] - fpos[full.parents[q]]
            sub_mask[c, k] = True
            acc += reduced.fraction[q]
            cumfrac[c, k] = acc
        cumfrac[c, len(chain) - 1 :] = 1.0  # the chain ends at the child sphere itself
    par = reduced.c_parent
    lca = np.zeros((C, C), dtype=np.int32)
    for a in range(C):
        for b in range(C):
            x, y = a, b
            while x != y:
                if x > y:
                    x = par[x]
                else:
                    y = par[y]
            lca[a, b] = x
    arrays = SkelArrays(
        parent=np.asarray(par, dtype=np.int32),
        sym=np.asarray(reduced.c_sym, dtype=np.int32),
        feet=np.asarray(reduced.c_feet, dtype=bool),
        leaf=np.asarray(reduced.is_leaf, dtype=bool),
        length=np.asarray(reduced.c_length, dtype=np.float64),
        pos=np.asarray(reduced.c_positions, dtype=np.float64),
        sub_t=sub_t,
        sub_mask=sub_mask,
        cumfrac=cumfrac,
        lca=lca,
    )
    return arrays


@float64
def skel_arrays(reduced, s_pad: int | None = None) -> SkelArrays:
    """JAX arrays of a :class:`rigjax.skeleton.ReducedSkeleton` (chains padded to ``s_pad``)."""
    return jax.device_put(skel_arrays_host(reduced, s_pad))


# ----------------------------------------------------------------------------------------------
# Term functions on flat batches (P,)


def _ramp(x, lo, a, hi, b):
    """Pinocchio's ``smoothInterp``: ``a`` below ``lo``, ``b`` above ``hi``, linear between."""
    return a + (b - a) * jnp.clip((x - lo) / (hi - lo), 0.0, 1.0)


def _norm(v):
    return jnp.sqrt(jnp.sum(v * v, axis=-1))


def _cos(u, v, un, vn):
    """Cosine of (u, v) given their norms; 0 where either is zero."""
    ok = (un > 0) & (vn > 0)
    return jnp.where(ok, jnp.sum(u * v, axis=-1) / jnp.where(ok, un * vn, 1.0), 0.0)


def _split_points(ga: GraphArrays, ps, n, target):
    """(P, T, 3) points at arc length ``target`` (P, T) from sphere ps (P,) along the path to n (P,)
    on ps's shortest-path tree, by binary lifting over ``ga.anc``."""
    pk = ps[:, None]
    v = jnp.broadcast_to(n[:, None], target.shape)

    def lift(i, v):
        k = ga.levels - 1 - i
        u = ga.anc[k][pk, v]
        return jnp.where(ga.dist[pk, u] >= target, u, v)

    v = jax.lax.fori_loop(0, ga.levels, lift, v)
    w = ga.pred[pk, v]
    av, aw = ga.dist[pk, v], ga.dist[pk, w]
    seg = av - aw
    lam = jnp.clip(jnp.where(seg > 0, (target - aw) / jnp.where(seg > 0, seg, 1.0), 1.0), 0.0, 1.0)
    xv, xw = ga.centres[v], ga.centres[w]
    return xw + lam[..., None] * (xv - xw)


def _static_terms(ga: GraphArrays, sa: SkelArrays, pp: PenaltyParams, j, ps, n):
    """Single-joint terms of joint j (P,) at sphere n (P,) with its parent at sphere ps (P,).

    Returns (basis (P, 6): dist, global_dot (parent part), foot, dup, dot, extrem; g (P,) graph
    distance; dist_nom (P,) bool)."""
    X, R = ga.centres, ga.radii
    p = jnp.maximum(sa.parent[j], 0)
    xn, xp = X[n], X[ps]
    rn, rp = R[n], R[ps]
    g = ga.dist[ps, n]
    play = pp.play * (rn + rp)
    L = sa.length[j]
    same = n == ps

    # 1. DistPF (short bones).
    dist_nom = (g >= 0.5 * BIG) | (g + play < 0.5 * L)
    b_dist = jnp.where(dist_nom, pp.nomatch, _ramp(L / (g + play), 0.5, 0.0, 2.0, 3.0) ** 3)

    # 2. GlobalDotPF, parent part (pairs at the same point are skipped).
    d = xn - xp
    dn = _norm(d)
    t = sa.pos[j] - sa.pos[p]
    tn = _norm(t)
    dot = _cos(d, t, dn, tn)
    use = (dn > 0) & (tn > 0)
    gdp = jnp.where(use, 0.5 * jnp.maximum(0.0, (4.0 * (1.0 - dot)) ** 2 - 0.1), 0.0)
    gdp = jnp.where(use & (dot < 0.0), pp.nomatch, gdp)

    # 5. FootPF: raw height above the lowest sphere centre.
    b_foot = jnp.where(sa.feet[j], xn[:, 1] - ga.foot_base, 0.0)

    # 6. DupPF: zero-length bone.
    b_dup = same.astype(X.dtype)

    # 7. DotPF over the chain's sub-bones; 0 when the bone has zero length.
    tgt = sa.cumfrac[j][:, :-1] * g[:, None]  # (P, S-1) internal split points
    pts = _split_points(ga, ps, n, tgt)
    seq = jnp.concatenate([xp[:, None], pts, xn[:, None]], axis=1)  # (P, S+1, 3)
    u = seq[:, 1:] - seq[:, :-1]
    tt = sa.sub_t[j]
    un, ttn = _norm(u), _norm(tt)
    c = jnp.where((un > 0) & (ttn > 0), _cos(u, tt, un, ttn), 1.0)
    per = 50.0 * ttn**2 * ((1.0 - c) * _ramp(c, -0.5, 6.0, 0.0, 1.0)) ** 2
    b_dot = jnp.where(same, 0.0, jnp.sum(jnp.where(sa.sub_mask[j], per, 0.0), axis=-1))

    # 8. ExtremPF: a leaf that could continue: some neighbour o of n with r_n <= 2 r_o,
    # dir(o - p) . dir(n - p) > 0.95 and dir(o - n) . dir(n - p) > 0.8.
    e, ln, big = ga.nbr_dir[n], ga.nbr_len[n], ga.nbr_big[n]  # (P, D, 3), (P, D), (P, D)
    dh = d / jnp.where(dn > 0, dn, 1.0)[:, None]
    c2 = jnp.sum(e * dh[:, None, :], axis=-1)
    a = ln * c2 + dn[:, None]  # (o - p) . dir(n - p)
    op2 = ln * ln + 2.0 * ln * dn[:, None] * c2 + (dn * dn)[:, None]  # |o - p|^2
    c1 = (a > 0) & (a * a > 0.95**2 * op2)
    ext = jnp.any(big & c1 & (c2 > 0.8), axis=-1)
    b_ext = (sa.leaf[j] & ~same & (dn > 0) & ext).astype(X.dtype)

    basis = jnp.stack([b_dist, gdp, b_foot, b_dup, b_dot, b_ext], axis=-1)
    return basis, g, dist_nom


def _taken_mask(ga: GraphArrays, sa: SkelArrays, match):
    """(B, N) bool: spheres on the graph path of any matched bone of each row (both ends)."""
    B, C = match.shape
    N = ga.radii.shape[0]
    matched = match >= 0
    m0 = jnp.maximum(match, 0)
    par = jnp.maximum(sa.parent, 0)
    bone = matched & (sa.parent >= 0)[None, :] & matched[:, par]  # (B, C)
    q = m0[:, par]  # parent sites (B, C)
    rows = jnp.broadcast_to(jnp.arange(B)[:, None], (B, C))
    taken0 = jnp.zeros((B, N + 1), dtype=bool)  # masked bones write into a dummy column N

    def body(st):
        taken, cur, _ = st
        for _ in range(_UNROLL):
            taken = taken.at[rows, jnp.where(bone, cur, N)].set(True)
            active = bone & (cur != q)
            cur = jnp.where(active, ga.pred[q, cur], cur)
        return taken, cur, jnp.any(active)

    taken, cur, _ = jax.lax.while_loop(lambda st: st[2], body, (taken0, m0, jnp.asarray(True)))
    taken = taken.at[rows, jnp.where(bone, cur, N)].set(True)
    return taken[:, :N]


def _dynamic_terms(
    ga: GraphArrays, sa: SkelArrays, pp: PenaltyParams, j, match, n, ps, g, active, taken, sidx
):
    """Terms of joint j (P,) at n (P,) that depend on the other matched joints of ``match`` (P, C):
    (P, 4) global_dot sibling part, sym, double, disjoint. ``taken`` (B, N) is indexed by ``sidx``
    (P,); ``active`` (P,) marks the pairs whose path is walked (valid, not already rejected)."""
    P, C = match.shape
    X, R = ga.centres, ga.radii
    cidx = jnp.arange(C)
    rows = jnp.arange(P)
    matched = match >= 0
    m0 = jnp.maximum(match, 0)
    p = jnp.maximum(sa.parent[j], 0)
    xn, rn = X[n], R[n]
    play = pp.play * (rn + R[ps])

    # 2. GlobalDotPF, sibling part: matched joints sharing the parent.
    v = xn[:, None, :] - X[m0]  # (P, C, 3)
    t = sa.pos[j][:, None, :] - sa.pos[None, :, :]
    vn, tn = _norm(v), _norm(t)
    dot = _cos(v, t, vn, tn)
    sib = matched & (sa.parent[None, :] == p[:, None]) & (cidx[None, :] != j[:, None]) & (vn > 0) & (tn > 0)
    sib = sib & (sa.parent[j] >= 0)[:, None]
    gds = jnp.sum(jnp.where(sib, 0.5 * jnp.maximum(0.0, (2.0 * (1.0 - dot)) ** 2 - 0.5), 0.0), axis=-1)
    gds = jnp.where(jnp.any(sib & (dot < -0.5), axis=-1), pp.nomatch, gds)

    # 3. SymPF: only when the symmetric partner and its parent are matched.
    s = sa.sym[j]
    s0 = jnp.maximum(s, 0)
    sp = jnp.maximum(sa.parent[s0], 0)
    has = (s >= 0) & matched[rows, s0] & (sa.parent[s0] >= 0) & matched[rows, sp]
    ss, ssp = m0[rows, s0], m0[rows, sp]
    sd = ga.dist[ssp, ss]
    splay = pp.play * (R[ss] + R[ssp])
    zero = (g <= 0) | (sd <= 0)
    noc = jnp.minimum(2.0, jnp.maximum(g / jnp.where(zero, 1.0, sd), sd / jnp.where(zero, 1.0, g)))
    noc = jnp.where(zero, 2.0, noc)
    ratio = jnp.maximum(sd / (g + play), g / (sd + splay))
    b_sym = jnp.where(has, jnp.maximum(0.0, (0.2 * noc + 0.8 * ratio) ** 3 - 1.2), 0.0)

    # 4. DoublePF: walk path(n -> ps) excluding ps; position i from n.
    def body(st):
        cur, it, dbl, dnom, _ = st
        for _ in range(_UNROLL):
            act = active & (cur != ps)
            hit = act & taken[sidx, cur]
            dnom = dnom | (hit & (R[cur] < pp.double_min_radius))
            dbl = dbl + jnp.where(hit, 0.5 / (it + 1.0) ** 2, 0.0)
            cur = jnp.where(act, ga.pred[ps, cur], cur)
            it = it + 1
        return cur, it, dbl, dnom, jnp.any(act & (cur != ps))

    init = (n, jnp.asarray(0, dtype=jnp.int32), jnp.zeros(P), jnp.zeros(P, dtype=bool), jnp.asarray(True))
    _, _, dbl, dnom, _ = jax.lax.while_loop(lambda st: st[-1], body, init)
    b_double = jnp.where(dnom, pp.nomatch, jnp.where(dbl > 0, dbl + 0.5, 0.0))

    # 9. DisjointPF: matched i not j or its parent, with a = LCA(j, i):
    # (g(n, a) + g(a, i) + r_n + r_i) / (g(n, i) + r_n + r_i) > 2.
    a = sa.lca[j]  # (P, C)
    ma = m0[rows[:, None], a]
    use = matched & (cidx[None, :] != j[:, None]) & (cidx[None, :] != p[:, None]) & matched[rows[:, None], a]
    rr = rn[:, None] + R[m0]
    num = ga.dist[n[:, None], ma] + ga.dist[ma, m0] + rr
    den = ga.dist[n[:, None], m0] + rr
    b_dis = jnp.sum(use & (num > 2.0 * den), axis=-1).astype(X.dtype)
    return jnp.stack([gds, b_sym, b_double, b_dis], axis=-1)


def _combine(pp, weights, static6, dyn4):
    """(P, 9) basis and (P,) total from the single-joint and the dynamic terms."""
    gd = static6[:, 1] + dyn4[:, 0]
    gd = jnp.where(gd >= pp.nomatch, pp.nomatch, gd)
    basis = jnp.stack(
        [
            static6[:, 0],
            gd,
            dyn4[:, 1],
            dyn4[:, 2],
            static6[:, 2],
            static6[:, 3],
            static6[:, 4],
            static6[:, 5],
            dyn4[:, 3],
        ],
        axis=-1,
    )
    wb = basis * weights
    rejected = jnp.any(basis >= pp.nomatch, axis=-1) | jnp.any(wb > pp.cap, axis=-1)
    return basis, jnp.where(rejected, pp.reject, jnp.sum(wb, axis=-1))


def combine_basis(static6, dyn4, nomatch: float | None = None) -> np.ndarray:
    """(P, 9) basis (numpy) from :data:`static_table`'s (P, 6) and :data:`score_pairs`'s (P, 4);
    ``nomatch`` defaults to the packaged ``[embedding] nomatch``."""
    nomatch = default_options().embedding.nomatch if nomatch is None else nomatch
    static6, dyn4 = np.asarray(static6), np.asarray(dyn4)
    gd = np.minimum(static6[:, 1] + dyn4[:, 0], nomatch)
    cols = [static6[:, 0], gd, dyn4[:, 1], dyn4[:, 2], static6[:, 2], static6[:, 3], static6[:, 4]]
    return np.stack(cols + [static6[:, 5], dyn4[:, 3]], axis=-1)


# ----------------------------------------------------------------------------------------------
# Kernels


def _score_candidates(ga, sa, pp, weights, joint, match, cand, dynamic=True):
    B, C = match.shape
    K = cand.shape[1]
    sidx = jnp.repeat(jnp.arange(B), K)
    j = jnp.maximum(joint, 0)[sidx]
    m = match[sidx]
    valid = (cand >= 0).ravel()
    n = jnp.maximum(cand, 0).ravel()
    p = jnp.maximum(sa.parent[j], 0)
    ps = jnp.maximum(m[jnp.arange(B * K), p], 0)
    st, g, dist_nom = _static_terms(ga, sa, pp, j, ps, n)
    if dynamic:
        taken = _taken_mask(ga, sa, match)
        dyn = _dynamic_terms(ga, sa, pp, j, m, n, ps, g, valid & ~dist_nom, taken, sidx)
    else:
        dyn = jnp.zeros((B * K, 4))
    basis, total = _combine(pp, weights, st, dyn)
    root = joint[sidx] <= 0
    basis = jnp.where(root[:, None], 0.0, basis)
    total = jnp.where(root, 0.0, total)
    total = jnp.where(valid, total, jnp.inf)
    return total.reshape(B, K), basis.reshape(B, K, 9)


#: ``score_candidates(ga, sa, pp, weights (9,), joint (B,), match (B, C), cand (B, K), dynamic=True)``
#: -> ``(total (B, K), basis (B, K, 9))``. ``joint[b]`` is the reduced joint row b places (its parent
#: must be matched), ``match[b]`` its partial embedding (sphere per reduced joint, -1 unmatched),
#: ``cand[b]`` the candidate spheres (-1 padding: total ``inf``). Rows with ``joint <= 0`` (the root)
#: cost 0. ``dynamic=False`` leaves out every term that depends on joints other than the parent.
_score_candidates_jit = jax.jit(_score_candidates, static_argnames="dynamic")
score_candidates = float64(_score_candidates_jit)


def _static_table(ga, sa, pp, weights, joint, parent_site, cand):
    valid = cand >= 0
    j = jnp.maximum(joint, 1)
    ps = jnp.maximum(parent_site, 0)
    n = jnp.maximum(cand, 0)
    st, _, _ = _static_terms(ga, sa, pp, j, ps, n)
    w = weights[jnp.asarray([0, 4, 5, 6, 7])]
    rest = st[:, jnp.asarray([0, 2, 3, 4, 5])]
    wb = rest * w
    bad = jnp.any(rest >= pp.nomatch, axis=-1) | jnp.any(wb > pp.cap, axis=-1)
    rest_w = jnp.where(bad | ~valid, jnp.inf, jnp.sum(wb, axis=-1))
    return rest_w, jnp.where(valid, st[:, 1], pp.nomatch), st


#: ``static_table(ga, sa, pp, weights, joint (P,), parent_site (P,), cand (P,))`` ->
#: ``(rest (P,), gd_parent (P,), static (P, 6))``: the weighted sum of dist, foot, dup, dot and
#: extrem (``inf`` if one of them rejects), the unweighted parent part of global_dot (``nomatch`` if
#: it rejects), and the six unweighted single-joint terms (dist, global_dot parent part, foot, dup,
#: dot, extrem).
_static_table_jit = jax.jit(_static_table)
static_table = float64(_static_table_jit)


def _score_pairs(ga, sa, pp, weights, states, sidx, joint, cand, rest, gdp):
    P = cand.shape[0]
    valid = cand >= 0
    j = jnp.maximum(joint, 1)
    n = jnp.maximum(cand, 0)
    m = states[sidx]
    p = jnp.maximum(sa.parent[j], 0)
    ps = jnp.maximum(m[jnp.arange(P), p], 0)
    g = ga.dist[ps, n]
    ok = valid & jnp.isfinite(rest) & (gdp < pp.nomatch)
    walk = valid & (g < 0.5 * BIG) & (g + pp.play * (ga.radii[n] + ga.radii[ps]) >= 0.5 * sa.length[j])
    taken = _taken_mask(ga, sa, states)
    dyn = _dynamic_terms(ga, sa, pp, j, m, n, ps, g, walk, taken, sidx)
    wgd = weights[1] * (gdp + dyn[:, 0])
    w3 = dyn[:, 1:] * weights[jnp.asarray([2, 3, 8])]
    bad = ~ok | (dyn[:, 0] >= pp.nomatch) | jnp.any(dyn[:, 1:] >= pp.nomatch, axis=-1)
    bad = bad | (wgd > pp.cap) | jnp.any(w3 > pp.cap, axis=-1)
    total = jnp.where(bad, pp.reject, jnp.where(ok, rest, 0.0) + wgd + jnp.sum(w3, axis=-1))
    return jnp.where(valid, total, jnp.inf), dyn


#: ``score_pairs(ga, sa, pp, weights, states (B, C), sidx (P,), joint (P,), cand (P,), rest (P,),
#: gd_parent (P,))`` -> ``(total (P,), dynamic (P, 4))``: pair i places ``joint[i]`` at ``cand[i]``
#: (-1 padding) in the partial embedding ``states[sidx[i]]``, with its single-joint part from
#: :data:`static_table`; ``dynamic`` holds the unweighted global_dot sibling part, sym, double and
#: disjoint. Equal to :data:`score_candidates`'s total and basis (:func:`combine_basis`).
_score_pairs_jit = jax.jit(_score_pairs)
score_pairs = float64(_score_pairs_jit)


def kernel_cache_size() -> int:
    """Number of compiled versions of the three kernels in this process."""
    return sum(f._cache_size() for f in (_score_candidates_jit, _static_table_jit, _score_pairs_jit))
