"""Discrete embedding: candidate sites, beam and exact best-first search, path splitting.

The search runs on the CPU in Python (numpy); every batch of candidate scores is one call of a
jitted kernel of :mod:`rigjax.penalties`:

1. the single-joint table: every (joint, candidate, parent candidate) that survives the cheap hard
   rejections (no path, path too short, parent direction) is scored once with
   :data:`~rigjax.penalties.static_table` (fixed-size chunks);
2. each expansion scores (partial embedding, candidate) pairs whose lower bound (g + single-joint
   part + h) is below the bound with :data:`~rigjax.penalties.score_pairs`, which adds the terms
   that depend on the other placed joints.

Heuristic. Joints are placed in index order (parents first). A partial embedding with joints
``0..m-1`` placed has cost ``g`` = the sum of the incremental penalties so far, and
``h = sum_{j >= m} hmin[j, site(parent j)]`` if the parent is placed, else ``hfloor[j]``, where
``hmin[j, b]`` is the best penalty of joint j over its candidates with *only its parent* placed at
sphere b, and ``hfloor[j] = min_b hmin[j, b]``. Every penalty term is non-negative and can only grow
when more joints are placed (more siblings, partners, taken spheres, disjoint pairs), and a
candidate rejected with fewer joints placed is rejected with more, so ``h`` never exceeds the true
remaining cost of any completion within the budget: it is admissible (tested against exhaustive
enumeration). Pinocchio's heuristic uses the same per-joint minimum evaluated with the whole
partial embedding (tighter, and admissible by the same argument: the notes' "not strictly
admissible" does not hold for these monotone terms) but leaves out the joints whose parent is not
placed.

The exact search prunes with a tighter bound that is admissible by the same argument: an unplaced
joint whose parent is placed carries its whole unplaced subtree, ``htree[j, b] = min_k (stat[j, k,
b] + sum_{c child of j} htree[c, k])`` (a min-sum over the tree from the leaves up: the least
single-joint total of the subtree with j's parent at b). It still pops states in the order of the
simpler f (which finds complete embeddings early), skipping the states the subtree bound rules out,
and proves the same optimum sooner: with the seed beam's embedding as the bound, 12 of the 30 dev
meshes below are proved with no expansion at all (the hard proofs, driven by the pairwise terms,
are about as long as before).

Exact (``beam_width = 0``, the default): best-first branch and bound with a budget. A layered beam
of width ``exact_seed_beam`` gives a first complete embedding and bound U; then states are popped
in f = g + h order (``pop_batch`` per kernel call) and children are kept only if f < U, U dropping
whenever a better complete embedding appears; the search ends when no state has f < U, which
proves the best found optimal (``report["optimal"] = True``): an embedding of minimum total penalty
("exact" = the minimum of :func:`score_embedding` over every assignment of candidate sites with no
rejected joint and total below the budget; ties may be broken differently than in Pinocchio). If
``exact_max_expansions`` states have been expanded first, the best found so far is returned with
``report["optimal"] = False`` and ``report["lower_bound"]`` (the smallest f left: no embedding is
cheaper); if nothing was found by then, :class:`~rigjax.errors.EmbeddingError` says so. The budget
counts expanded states, not seconds, so a mesh gets the same embedding and the same ``optimal`` at
any machine load; ``exact_time_limit > 0`` adds a wall-clock cut as a safety net (off by default:
its result then depends on the machine), and ``report["stopped_by"]`` says what ended the search
(``"proved"``, ``"expansions"``, ``"time"``; None when no exact search ran). On 30 dev human-like
meshes (``benchmarks/bench_search_optimal.py``) the proof took at most 68k expansions (median 271,
well under a second) except on two pathological ones (0.5M-0.8M expansions, 60-110 s: totals near
the budget); the default budget, 70k expansions, covers the others and costs about what the old
5-second cut did (an expansion: 50-400 us of CPU, about 100 us on long proofs).

Beam (``beam_width = W > 0``, the heuristic): depth by depth, the W partial embeddings of lowest f
are extended by every candidate of the next joint, and the best complete one wins
(``report["optimal"]`` True when no state was dropped, else None: not checked). If the beam dropped
states and found nothing, the exact search runs (``report["fallback"]``). A width-16 beam finds
the exact embedding on the 10 dev reference meshes, but it missed it on 6 of the 30 meshes above.
"""

from __future__ import annotations

import heapq
import math
import time
from collections import OrderedDict
from dataclasses import dataclass

import jax
import numpy as np

from . import penalties as P
from ._x64 import float64
from .errors import EmbeddingError, SkeletonError
from .geometry import next_pow2
from .params import EmbeddingParams, default_options
from .spheres import mirror_plane_x

# ----------------------------------------------------------------------------------------------
# Candidate sites


def limb_vertices(graph) -> np.ndarray:
    """(n,) bool: extremity spheres (Pinocchio's ``limbVerts``).

    Sphere i qualifies if, approached from some neighbour e1, no neighbour e2 with
    ``r_i <= 2 r_e2`` continues straight on: ``dir(e2 - i) . dir(i - e1) > 0.8``.
    """
    n = graph.n
    E = np.asarray(graph.edges, dtype=np.int64).reshape(-1, 2)
    if n == 0 or len(E) == 0:
        return np.zeros(n, dtype=bool)
    src = np.concatenate([E[:, 0], E[:, 1]])
    dst = np.concatenate([E[:, 1], E[:, 0]])
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    slot = np.arange(len(src)) - np.searchsorted(src, src)
    D = int(slot.max()) + 1
    u = np.zeros((n, D, 3))
    mask = np.zeros((n, D), dtype=bool)
    big = np.zeros((n, D), dtype=bool)
    d = graph.centres[dst] - graph.centres[src]
    dn = np.linalg.norm(d, axis=1)
    u[src, slot] = d / np.where(dn > 0, dn, 1.0)[:, None]  # dir(e - i)
    mask[src, slot] = True
    big[src, slot] = graph.radii[src] <= 2.0 * graph.radii[dst]
    # cos[i, a, b] = dir(e2_b - i) . dir(i - e1_a) = -u_a . u_b
    cos = -np.matmul(u, u.transpose(0, 2, 1))
    cont = (cos > 0.8) & (big & mask)[:, None, :]
    return np.any(mask & ~cont.any(axis=2), axis=1)


def fat_vertices(graph, count: int = 50) -> np.ndarray:
    """(n,) bool: the ``count`` largest spheres, ties included (all if fewer)."""
    n = graph.n
    if n <= count:
        return np.ones(n, dtype=bool)
    cutoff = np.sort(graph.radii)[n - count]
    return graph.radii >= cutoff


def _parse_hint(graph, name, value) -> np.ndarray:
    try:
        if len(value) == 2 and np.ndim(value[0]) == 1:
            point, radius = np.asarray(value[0], dtype=np.float64), float(value[1])
        else:
            point, radius = np.asarray(value, dtype=np.float64), None
    except (TypeError, ValueError):
        point = None
    if point is None or point.shape != (3,) or not np.all(np.isfinite(point)):
        raise EmbeddingError(
            f"hint for {name!r} must be (x, y, z) or ((x, y, z), radius), got {value!r}", joint=name
        )
    d = np.linalg.norm(graph.centres - point, axis=1)
    if radius is not None:
        inside = np.flatnonzero(d <= radius)
        if len(inside):
            return inside.astype(np.int64)
    return np.asarray([int(np.argmin(d))], dtype=np.int64)


def candidate_sites(
    graph, reduced, params: EmbeddingParams | None = None, hints: dict | None = None
) -> tuple:
    """Candidate spheres of each reduced joint (Pinocchio's ``computePossibilities``).

    Fat joints: the ``fat_count`` largest spheres; else leaves: extremity spheres; else all spheres.
    ``hints`` maps full-skeleton joint names (that are reduced joints) to ``(x, y, z)`` (the
    nearest sphere) or ``((x, y, z), radius)`` (the spheres within radius of the point, or the
    nearest if none is): it replaces that joint's candidates. ``params`` (``fat_count``) defaults
    to the packaged ``[embedding]``. Returns a tuple of C int64 arrays.
    """
    p = default_options().embedding if params is None else params
    fat = np.flatnonzero(fat_vertices(graph, p.fat_count))
    limb = np.flatnonzero(limb_vertices(graph))
    every = np.arange(graph.n)
    leaf = reduced.is_leaf
    out = []
    for c in range(reduced.n_joints):
        out.append(fat if reduced.c_fat[c] else limb if leaf[c] else every)
    if p.midline_factor > 0 and len(fat):
        # Unpaired fat joints on the template's midplane (hips, shoulders, head) lie on the
        # character's mirror plane: a big sphere in one eye, ear or crest of a cartoon head is not
        # the head (not in the original; 0 = Pinocchio's candidates).
        x0 = mirror_plane_x(graph.centres, graph.radii)
        mid = fat[np.abs(graph.centres[fat, 0] - x0) <= p.midline_factor * graph.radii[fat]]
        for c in range(reduced.n_joints):
            on_plane = reduced.c_sym[c] < 0 and abs(reduced.c_positions[c][0]) < 1e-9
            if len(mid) and reduced.c_fat[c] and on_plane:
                out[c] = mid
    full = reduced.full
    for name, value in (hints or {}).items():
        f = full.index(name)  # SkeletonError for an unknown name
        c = reduced.f_to_c[f]
        if c < 0:
            kept = ", ".join(full.names[x] for x in reduced.c_to_f)
            raise SkeletonError(
                f"cannot hint {name!r}: it is removed from the reduced skeleton (degree 2); "
                f"hint one of {kept}"
            )
        out[c] = _parse_hint(graph, name, value)
    return tuple(np.asarray(x, dtype=np.int64) for x in out)


# ----------------------------------------------------------------------------------------------
# Path splitting


def _point_at(pts: np.ndarray, arc: np.ndarray, s: float) -> np.ndarray:
    k = int(np.searchsorted(arc, s, side="left"))
    if k <= 0:
        return pts[0].copy()
    if k >= len(arc):
        return pts[-1].copy()
    seg = arc[k] - arc[k - 1]
    lam = 1.0 if seg <= 0 else (s - arc[k - 1]) / seg
    return pts[k - 1] + lam * (pts[k] - pts[k - 1])


def split_paths(graph, reduced, sites) -> np.ndarray:
    """(J, 3) full-skeleton joints (normalized) from reduced-joint sites (C,).

    Reduced joints sit at their sphere centres; the removed joints of each chain lie along the
    graph path from the parent's sphere at arc length ``(sum of fractions from the parent) *
    path length``.
    """
    sites = np.asarray(sites, dtype=np.int64)
    full = reduced.full
    out = np.zeros((full.n_joints, 3))
    X = graph.centres
    for c, f in enumerate(reduced.c_to_f):
        out[f] = X[sites[c]]
    for c in range(1, reduced.n_joints):
        chain = P.chain_top_down(reduced, c)
        if len(chain) < 2:
            continue
        q, s = int(sites[reduced.c_parent[c]]), int(sites[c])
        path = graph.path(q, s)
        if not path:
            raise EmbeddingError(
                f"no graph path between the spheres of {full.names[reduced.c_to_f[c]]!r} and its parent",
                joint=full.names[reduced.c_to_f[c]],
            )
        pts = X[path]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        acc = 0.0
        for fj in chain[:-1]:
            acc += reduced.fraction[fj]
            out[fj] = _point_at(pts, arc, acc * arc[-1])
    return out


# ----------------------------------------------------------------------------------------------
# The problem: padded arrays, candidates, the single-joint table, counted kernel calls


class _DeviceCache:
    """A small LRU store of device arrays keyed by value (bytes of what they were built from), so
    that meshes sharing a skeleton, weights or constants share one device copy, distinct values
    never alias, and the store stays bounded."""

    def __init__(self, maxsize: int):
        self.maxsize = maxsize
        self.store: OrderedDict = OrderedDict()

    def get(self, key, make):
        if key in self.store:
            self.store.move_to_end(key)
            return self.store[key]
        value = self.store[key] = make()
        while len(self.store) > self.maxsize:
            self.store.popitem(last=False)
        return value


# Device copies of what does not change between meshes (skeleton arrays, penalty constants,
# weights) and the kernel shapes already compiled by :meth:`_Problem.warm`. Graph arrays are
# rebuilt for every call.
_DEVICE = _DeviceCache(64)
_WARM = _DeviceCache(256)


def _value_key(tag: str, arrays) -> tuple:
    """A hashable key of numpy arrays by value (shape, dtype and bytes)."""
    return (tag,) + tuple((a.shape, a.dtype.str, a.tobytes()) for a in map(np.asarray, arrays))


class _Problem:
    """Padded graph/skeleton arrays, candidates, weights; counts kernel calls and compile time."""

    def __init__(self, graph, reduced, weights=None, params: EmbeddingParams | None = None, hints=None,
                 cands=None):  # fmt: skip
        self.graph, self.reduced = graph, reduced
        p = self.params = default_options().embedding if params is None else params
        w = P.default_weights() if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (9,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be 9 finite non-negative numbers, got {w!r}")
        self.w = w
        self.weights = _DEVICE.get(_value_key("weights", [w]), lambda: jax.device_put(w))
        self.ga = P.graph_arrays(graph)
        host = P.skel_arrays_host(reduced)
        self.sa = _DEVICE.get(_value_key("skeleton", host), lambda: jax.device_put(host))
        consts = (p.dist_play_factor, p.double_min_radius, p.nomatch, p.reject_value, p.single_term_cap)
        self.pp = _DEVICE.get(("params",) + consts, lambda: P.penalty_params(p))
        self.C = reduced.n_joints
        self.parent = np.asarray(reduced.c_parent)
        self.cands = cands if cands is not None else candidate_sites(graph, reduced, p, hints)
        self.budget = float(p.budget)
        self.reject = float(p.reject_value)
        self.cap = float(p.single_term_cap)
        self.nomatch = float(p.nomatch)
        self.stats = dict(kernel_calls=0, scored=0, compile_seconds=0.0, kernel_seconds=0.0)
        self.chunk = int(p.kernel_chunk)
        self.small = min(self.chunk, int(p.kernel_chunk_small))
        self.state_pad = next_pow2(p.state_pad, 8)

    def name(self, c: int) -> str:
        return self.reduced.full.names[self.reduced.c_to_f[c]]

    def size(self, n: int) -> int:
        """Padded pair count of a kernel call: one of two fixed sizes."""
        return self.small if n <= self.small else self.chunk

    def warm(self):
        """Compile every kernel shape this problem's bucket can use, once per process, so that a
        later mesh of the same bucket compiles nothing whatever its candidate counts."""
        key = (
            self.ga.dist.shape,
            self.ga.nbr_dir.shape,
            self.sa.sub_mask.shape,
            self.state_pad,
            self.chunk,
            self.small,
        )
        if key in _WARM.store:
            return
        C = self.C
        for size in sorted({self.small, self.chunk}):
            z = np.zeros(size, np.int32)
            self._call(P.static_table, z + 1, z, z - 1)
            states = np.full((self.state_pad, C), -1, np.int32)
            self._call(P.score_pairs, states, z, z + 1, z - 1, np.full(size, np.inf), np.zeros(size))
        _WARM.get(key, lambda: True)

    def _launch(self, fn, *args, **kw):
        """Dispatch a kernel call (asynchronous); compile time is counted here."""
        before = P.kernel_cache_size()
        t0 = time.perf_counter()
        out = fn(self.ga, self.sa, self.pp, self.weights, *args, **kw)
        if P.kernel_cache_size() > before:
            out = jax.block_until_ready(out)
            self.stats["compile_seconds"] += time.perf_counter() - t0
        self.stats["kernel_calls"] += 1
        return out

    def _fetch(self, out):
        t0 = time.perf_counter()
        out = tuple(np.asarray(o) for o in out) if isinstance(out, tuple) else np.asarray(out)
        self.stats["kernel_seconds"] += time.perf_counter() - t0
        return out

    def _call(self, fn, *args, **kw):
        return self._fetch(self._launch(fn, *args, **kw))

    # -- single-joint table -------------------------------------------------------------------

    def build_table(self):
        """Score every (joint j >= 1, candidate k, parent candidate q) with the single-joint kernel.

        Sets ``stat[j]`` (K_j, Kq_j) the weighted single-joint total (inf if rejected), ``rest[j]``
        and ``gdp[j]`` its parts (see :data:`rigjax.penalties.static_table`), ``qidx[j]`` (n,) the
        parent-candidate index of each sphere (-1 if none), ``hmin`` (C, n) the best total over
        k (inf where the sphere is no parent candidate) and ``hfloor`` (C,) its minimum."""
        C, n = self.C, self.graph.n
        X, R, D = self.graph.centres, self.graph.radii, self.graph.dist
        play = float(self.params.dist_play_factor)
        pos = np.asarray(self.reduced.c_positions)
        jj, bb, cc, feas = [], [], [], {}
        for j in range(1, C):
            cj, cq = self.cands[j], self.cands[self.parent[j]]
            # Cheap hard rejections first (no path, path too short, parent direction dot < 0):
            # only the survivors go through the kernel.
            g = D[np.ix_(cj, cq)]
            ok = np.isfinite(g) & (
                g + play * (R[cj][:, None] + R[cq][None, :]) >= 0.5 * self.reduced.c_length[j]
            )
            d = X[cj][:, None, :] - X[cq][None, :, :]
            t = pos[j] - pos[self.parent[j]]
            ok &= ~((d @ t < 0) & (np.linalg.norm(d, axis=-1) > 0) & (np.linalg.norm(t) > 0))
            k, q = np.nonzero(ok)
            feas[j] = (k, q)
            jj.append(np.full(len(k), j, np.int32))
            bb.append(cq[q].astype(np.int32))
            cc.append(cj[k].astype(np.int32))
        jj, bb, cc = (np.concatenate(x) if x else np.zeros(0, np.int32) for x in (jj, bb, cc))
        rest = np.empty(len(jj))
        gdp = np.empty(len(jj))
        chunk = self.chunk
        pending = []
        # Padded once (a padded pair is joint 1 at sphere -1: scored and dropped), sliced per call.
        padded = [np.full(len(jj) + chunk, v, np.int32) for v in (1, 0, -1)]
        for a, x in zip(padded, (jj, bb, cc)):
            a[: len(x)] = x
        for s in range(0, len(jj), chunk):  # dispatch every chunk, then collect
            e = min(s + chunk, len(jj))
            size = self.size(e - s)
            pending.append((s, e, self._launch(P.static_table, *(a[s : s + size] for a in padded))))
            self.stats["scored"] += e - s
        for s, e, out in pending:
            r, g, _ = self._fetch(out)
            rest[s:e], gdp[s:e] = r[: e - s], g[: e - s]
        wgd = self.w[1] * gdp
        stat = np.where((gdp < self.nomatch) & (wgd <= self.cap), rest + wgd, np.inf)
        self.rest, self.gdp, self.stat, self.qidx = {}, {}, {}, {}
        self.hmin = np.full((C, n), np.inf)
        off = 0
        for j in range(1, C):
            k, q = feas[j]
            cq = self.cands[self.parent[j]]
            shape = (len(self.cands[j]), len(cq))
            sl = slice(off, off + len(k))
            off += len(k)
            for name, src, fill in (
                ("rest", rest, np.inf),
                ("gdp", gdp, self.nomatch),
                ("stat", stat, np.inf),
            ):
                a = np.full(shape, fill)
                a[k, q] = src[sl]
                getattr(self, name)[j] = a
            self.qidx[j] = np.full(n, -1, np.int64)
            self.qidx[j][cq] = np.arange(len(cq))
            self.hmin[j, cq] = self.stat[j].min(axis=0)
        self.hfloor = np.zeros(C)
        for j in range(1, C):
            self.hfloor[j] = self.hmin[j][self.cands[self.parent[j]]].min()
        # The exact search's bound over whole subtrees: htree[j, b] = the least single-joint total
        # of j's subtree with j's parent at sphere b (a min-sum over the tree, children first).
        # Every real increment is at least its single-joint total, so it is admissible, and it is
        # never below hmin[j, b] plus the descendants' hfloor: the same optimum, proved sooner.
        self.children = [[c for c in range(1, C) if self.parent[c] == j] for j in range(C)]
        self.htree = np.full((C, n), np.inf)
        for j in range(C - 1, 0, -1):
            below = np.zeros(len(self.cands[j]))
            for c in self.children[j]:
                below = below + self.htree[c, self.cands[j]]
            self.htree[j, self.cands[self.parent[j]]] = (self.stat[j] + below[:, None]).min(axis=0)

    def h_after(self, m: int, sites: np.ndarray, tree: bool = False) -> np.ndarray:
        """(R, K_m): heuristic after placing joint m at each candidate in states ``sites`` (R, C);
        ``tree``: the subtree bound ``htree`` (the exact search) instead of ``hmin``/``hfloor``."""
        R, K = len(sites), len(self.cands[m])
        h = np.zeros((R, K))
        # With ``tree`` each unplaced joint whose parent is placed carries its whole subtree, so
        # the joints below it add nothing more; without, each adds its own floor.
        table = self.htree if tree else self.hmin
        for j in range(m + 1, self.C):
            pj = self.parent[j]
            if pj < m:
                h += table[j, sites[:, pj]][:, None]
            elif pj == m:
                h += table[j, self.cands[m]][None, :]
            elif not tree:
                h += self.hfloor[j]
        return h

    def roots(self, tree: bool = False):
        """States with only the root placed: (sites (R, C), pen (R,), f (R,)), f < budget; with
        ``tree`` also (R,) the subtree bound ``ft`` (:meth:`h_after`), kept where ``ft`` < budget."""
        root = self.cands[0]
        sites = np.full((len(root), self.C), -1, dtype=np.int32)
        sites[:, 0] = root
        f = np.zeros(len(root))
        ft = np.zeros(len(root))
        for j in range(1, self.C):
            f += self.hmin[j, root] if self.parent[j] == 0 else self.hfloor[j]
            if self.parent[j] == 0:
                ft += self.htree[j, root]
        keep = (ft if tree else f) < self.budget
        out = sites[keep], np.zeros(int(keep.sum())), f[keep]
        return (*out, ft[keep]) if tree else out

    # -- expansion ----------------------------------------------------------------------------

    def expand(self, sites: np.ndarray, pens: np.ndarray, depth: np.ndarray, bound: float,
               tree: bool = False):
        """Children of states ``sites`` (R, C) with ``depth[r]`` joints placed, f < ``bound``.

        Returns (sites (R', C), pen (R',), f (R',), depth (R',)); one kernel call per ``chunk``
        pairs from at most ``state_pad`` states. Candidates whose single-joint lower bound already
        reaches ``bound`` are not scored. With ``tree``, children are kept by the subtree bound
        ``ft`` < ``bound`` instead, and (R',) ``ft`` is returned last."""
        pj_r, pj_k, pj_m, pj_h, pj_ht = [], [], [], [], []
        for m in np.unique(depth):
            m = int(m)
            rows = np.flatnonzero(depth == m)
            st = sites[rows]
            q = self.qidx[m][st[:, self.parent[m]]]
            stat = self.stat[m][:, q].T  # (R, K)
            h = self.h_after(m, st)
            ht = self.h_after(m, st, tree=True) if tree else h
            lb = pens[rows][:, None] + stat + ht
            r, k = np.nonzero(lb < bound)
            pj_r.append(rows[r])
            pj_k.append(k)
            pj_m.append(np.full(len(r), m))
            pj_h.append(h[r, k])
            pj_ht.append(ht[r, k])
        r = np.concatenate(pj_r)
        order = np.argsort(r, kind="stable")
        r = r[order]
        k = np.concatenate(pj_k)[order]
        m = np.concatenate(pj_m).astype(np.int32)[order]
        h = np.concatenate(pj_h)[order]
        ht = np.concatenate(pj_ht)[order]
        if len(r) == 0:
            empty = np.zeros((0, self.C), np.int32), np.zeros(0), np.zeros(0), np.zeros(0, np.int32)
            return (*empty, np.zeros(0)) if tree else empty
        cand = np.empty(len(r), np.int32)
        rest = np.empty(len(r))
        gdp = np.empty(len(r))
        for mm in np.unique(m):
            sel = m == mm
            q = self.qidx[mm][sites[r[sel], self.parent[mm]]]
            cand[sel] = self.cands[mm][k[sel]]
            rest[sel] = self.rest[mm][k[sel], q]
            gdp[sel] = self.gdp[mm][k[sel], q]
        total = np.empty(len(r))
        chunk, Bp = self.chunk, self.state_pad
        starts = [0]  # chunks of at most `chunk` pairs drawn from at most `Bp` states (r sorted)
        while starts[-1] < len(r):
            s = starts[-1]
            e = min(s + chunk, len(r))
            u = np.unique(r[s:e])
            if len(u) > Bp:
                e = int(np.searchsorted(r, u[Bp - 1], side="right"))
            starts.append(e)
        for s, e in zip(starts[:-1], starts[1:]):
            rows_used, sidx = np.unique(r[s:e], return_inverse=True)
            states = np.full((Bp, self.C), -1, np.int32)
            states[: len(rows_used)] = sites[rows_used]
            pad = self.size(e - s) - (e - s)

            def padded(x, fill, dtype, s=s, e=e, pad=pad):
                return np.concatenate([x[s:e], np.full(pad, fill)]).astype(dtype)

            out, _ = self._call(
                P.score_pairs,
                states,
                np.concatenate([sidx, np.zeros(pad, np.int64)]).astype(np.int32),
                padded(m, 1, np.int32),
                padded(cand, -1, np.int32),
                padded(rest, np.inf, np.float64),
                padded(gdp, 0.0, np.float64),
            )
            total[s:e] = out[: e - s]
            self.stats["scored"] += e - s
        pen = pens[r] + total
        ok = (total < self.reject) & (pen < self.budget)
        f, ft = pen + h, pen + ht
        ok &= ft < bound
        child = sites[r[ok]].copy()
        child[np.arange(int(ok.sum())), m[ok]] = cand[ok]
        out = child, pen[ok], f[ok], m[ok] + 1
        return (*out, ft[ok]) if tree else out


# ----------------------------------------------------------------------------------------------
# Searches


@dataclass
class _Result:
    sites: np.ndarray | None = None
    penalty: float = math.inf
    expanded: int = 0
    dropped: int = 0
    deepest: int = 0
    deepest_penalty: float = math.inf
    final: tuple | None = None  # beam: the complete embeddings of the last layer (sites, penalties)
    optimal: bool | None = None  # exact: True when proved (nothing left below the best found)
    lower_bound: float = -math.inf  # exact: no complete embedding has a smaller total
    stopped_by: str | None = None  # exact: "proved", "expansions" or "time"
    seconds: float = 0.0
    cpu_seconds: float = 0.0  # process CPU time (all threads): far less inflated by load than seconds

    def reach(self, depth: np.ndarray, pen: np.ndarray):
        if len(depth) == 0:
            return
        d = int(depth.max())
        best = float(pen[depth == d].min())
        if d > self.deepest:
            self.deepest, self.deepest_penalty = d, best
        elif d == self.deepest:
            self.deepest_penalty = min(self.deepest_penalty, best)


def _augment_sum(augment: np.ndarray | None, sites: np.ndarray, depth: int) -> np.ndarray | float:
    """(R,) sum of ``augment[c, sites[:, c]]`` over the ``depth`` placed joints (0 without augment)."""
    if augment is None or len(sites) == 0:
        return 0.0
    c = np.arange(depth)
    return augment[c[None, :], sites[:, :depth]].sum(axis=1)


def _beam(pb: _Problem, width: int, augment: np.ndarray | None = None) -> _Result:
    """Layered beam search: keep the ``width`` lowest-f states per depth; best complete one wins.

    With ``augment`` (C, n), states are ranked by ``f - sum_c augment[c, site_c]`` instead of f
    (loss-augmented search for max-margin learning: ``augment`` is the per-joint loss against a
    good embedding). Feasibility (budget, cap) is still decided on the real penalty."""
    C = pb.C
    res = _Result()
    sites, pens, fs = pb.roots()
    res.reach(np.ones(len(sites), np.int32), pens)
    for m in range(1, C):
        if len(sites) == 0:
            return res
        if len(sites) > width:
            keep = np.argsort(fs - _augment_sum(augment, sites, m), kind="stable")[:width]
            res.dropped += len(sites) - width
            sites, pens, fs = sites[keep], pens[keep], fs[keep]
        res.expanded += len(sites)
        sites, pens, fs, depth = pb.expand(sites, pens, np.full(len(sites), m, np.int32), pb.budget)
        res.reach(depth, pens)
    if len(sites):
        b = int(np.argmin(pens - _augment_sum(augment, sites, C)))
        res.sites, res.penalty = sites[b], float(pens[b])
        res.final = (sites, pens)
    return res


def _astar(
    pb: _Problem,
    pop: int,
    incumbent: _Result | None = None,
    max_expansions: int | None = None,
    time_limit: float | None = None,
    wanted: float | None = None,
) -> _Result:
    """Best-first branch and bound: states in f order, kept only while their subtree bound ft
    (>= f, see :meth:`_Problem.h_after`) is below the best complete penalty found so far
    (initially the incumbent's, else the budget): the old search less the states that could not
    lead to a better embedding (the ``pop`` states of a batch are the next ones kept, so later
    batches may group states differently).

    Ends with ``optimal = True`` when no state with f below the best is left (the best found is
    the minimum; ``lower_bound`` = its penalty; ``stopped_by = "proved"``), or with ``optimal =
    False`` once ``max_expansions`` states have been expanded (``stopped_by = "expansions"``) or,
    only when ``time_limit`` is a positive number of seconds, that much wall time has passed
    (``"time"``); ``lower_bound`` is then the smallest ft left, a bound below every complete
    embedding not yet found. Without a time limit the clock never decides anything. ``wanted``:
    only embeddings below this total are searched for (as if one of that penalty were known)."""
    t0, c0 = time.perf_counter(), time.process_time()
    if time_limit is not None and time_limit <= 0:
        time_limit = None
    C = pb.C
    res = _Result()
    bound = pb.budget if wanted is None else min(pb.budget, float(wanted))
    if incumbent is not None and incumbent.sites is not None and incumbent.penalty < bound:
        res.sites, res.penalty = incumbent.sites, incumbent.penalty
        bound = incumbent.penalty
    heap: list = []
    seq = 0
    # States are popped in f order (the single-joint bound: the order that finds complete
    # embeddings early on dev) and kept only while the subtree bound ft >= f is below the bound.
    sites, pens, fs, fts = pb.roots(tree=True)
    keep = fts < bound
    for s, g, f, ft in zip(sites[keep], pens[keep].tolist(), fs[keep].tolist(), fts[keep].tolist()):
        heap.append((f, seq, g, 1, s, ft))
        seq += 1
    res.reach(np.ones(len(sites), np.int32), pens)
    heapq.heapify(heap)
    stopped_by = "proved"
    while heap and heap[0][0] < bound:
        if max_expansions is not None and res.expanded >= max_expansions:
            stopped_by = "expansions"
            break
        if time_limit is not None and time.perf_counter() - t0 >= time_limit:
            stopped_by = "time"
            break
        batch = []
        while heap and len(batch) < pop and heap[0][0] < bound:
            it = heapq.heappop(heap)
            if it[5] < bound:  # else nothing below it can beat the best found
                batch.append(it)
        if not batch:
            continue
        res.expanded += len(batch)
        sites = np.stack([it[4] for it in batch])
        pens = np.asarray([it[2] for it in batch])
        depth = np.asarray([it[3] for it in batch], dtype=np.int32)
        cs, cp, cf, cd, ct = pb.expand(sites, pens, depth, bound, tree=True)
        res.reach(cd, cp)
        done = cd == C
        if done.any():
            b = int(np.argmin(np.where(done, cp, np.inf)))
            if cp[b] < bound:
                res.sites, res.penalty, bound = cs[b], float(cp[b]), float(cp[b])
        live = ~done & (ct < bound)
        for s, g, f, d, t in zip(cs[live], cp[live].tolist(), cf[live].tolist(), cd[live].tolist(),
                                 ct[live].tolist()):
            heapq.heappush(heap, (f, seq, g, d, s, t))
            seq += 1
    out_of_budget = stopped_by != "proved"
    res.optimal, res.stopped_by = not out_of_budget, stopped_by
    left = [it[5] for it in heap if it[5] < bound]
    res.lower_bound = min(min(left), bound) if out_of_budget and left else bound
    res.seconds, res.cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    return res


# ----------------------------------------------------------------------------------------------
# Public API


@dataclass(frozen=True, eq=False)
class Embedding:
    """A discrete embedding.

    Attributes
    ----------
    sites : (C,) int64, sphere index of each reduced joint.
    joints : (J, 3) float64, full-skeleton joints after :func:`split_paths` (normalized units).
    penalty : float, weighted total discrete penalty.
    basis : (9,) float64, unweighted sums of the nine basis penalties (order of
        :data:`rigjax.penalties.BASIS_NAMES`).
    report : dict, search statistics (expanded, scored, kernel_calls, search_seconds,
        compile_seconds, table_seconds, beam_width, beam_exhausted, dropped, fallback, optimal,
        stopped_by, lower_bound, seed_penalty, exact_expanded, exact_seconds,
        exact_cpu_seconds, ...).
    """

    sites: np.ndarray
    joints: np.ndarray
    penalty: float
    basis: np.ndarray
    report: dict


def _score_sites(pb: _Problem, sites):
    """(total, basis (9,), per-joint totals (C-1,)) of a complete embedding, each joint scored
    given the joints before it (the search's two kernels; equal to :data:`score_candidates`)."""
    sites = np.asarray(sites)
    C = pb.C
    if sites.shape != (C,) or np.any(sites < 0) or np.any(sites >= pb.graph.n):
        raise ValueError(f"sites must be {C} sphere indices in [0, {pb.graph.n}), got {sites!r}")
    if C == 1:
        return 0.0, np.zeros(9), np.zeros(0)
    k = C - 1
    size = pb.size(k)
    if k > pb.state_pad or k > size:
        raise ValueError(f"skeleton too large ({C} reduced joints) for state_pad {pb.state_pad}")
    joint = np.zeros(size, np.int32)
    joint[:k] = np.arange(1, C)
    cand = np.full(size, -1, np.int32)
    cand[:k] = sites[1:]
    ps = np.zeros(size, np.int32)
    ps[:k] = sites[pb.parent[1:]]
    rest, gdp, st = pb._call(P.static_table, np.maximum(joint, 1), ps, cand)
    states = np.full((pb.state_pad, C), -1, np.int32)
    for j in range(1, C):
        states[j - 1, :j] = sites[:j]
    sidx = np.zeros(size, np.int32)
    sidx[:k] = np.arange(k)
    total, dyn = pb._call(P.score_pairs, states, sidx, np.maximum(joint, 1), cand, rest, gdp)
    per = total[:k]
    basis = P.combine_basis(st[:k], dyn[:k], pb.nomatch)
    return float(per.sum()), basis.sum(axis=0), per


@float64
def score_embedding(
    graph, reduced, sites, weights=None, params: EmbeddingParams | None = None
) -> tuple[float, np.ndarray]:
    """Penalty of a complete embedding ``sites`` (C,): ``(total, basis (9,))``.

    ``total`` is the sum over joints 1..C-1 of the incremental penalty given the joints before it
    (a rejected joint contributes ``reject_value`` = 2); ``basis`` the unweighted sums. The
    embedding fits iff ``total < budget`` and no joint was rejected. Any sites may be given (not
    only candidate spheres), e.g. a ground truth for weight learning. ``weights`` (9,) and
    ``params`` default to the packaged ones.
    """
    pb = _Problem(graph, reduced, weights, params, cands=())
    total, basis, _ = _score_sites(pb, sites)
    return total, basis


@dataclass(frozen=True, eq=False)
class SearchProblem:
    """A discrete search made ready (:func:`prepare_search`): candidates and the single-joint
    table scored, so that the search itself can run later (``discrete_embed(..., problem=)``).

    lower_bound : float, no complete embedding has a smaller total (the subtree bound at the
        root: a lower bound on the exact optimum, hence on any search's result); inf when nothing
        can fit (then ``error`` is the EmbeddingError the search raises).
    """

    graph: object
    reduced: object
    pb: object
    lower_bound: float
    error: EmbeddingError | None
    table_seconds: float
    table_stats: dict


@float64
def prepare_search(graph, reduced, weights=None, *, beam_width=None, hints=None,
                   params: EmbeddingParams | None = None) -> SearchProblem:
    """Candidates and the single-joint table of :func:`discrete_embed` (same arguments), and a
    lower bound on its result: screening many frames can skip those whose bound is already above
    what they would have to beat."""
    pb = _Problem(graph, reduced, weights, params, hints)
    p = pb.params
    width = int(p.beam_width if beam_width is None else beam_width)
    pb.state_pad = next_pow2(max(pb.state_pad, width, int(p.pop_batch), int(p.exact_seed_beam)), 8)
    pb.warm()
    for c, cs in enumerate(pb.cands):
        if len(cs) == 0:
            err = EmbeddingError(
                f"no candidate sphere for joint {pb.name(c)!r}", joint=pb.name(c), best_penalty=0.0
            )
            return SearchProblem(graph, reduced, pb, math.inf, err, 0.0, dict(pb.stats))
    t0 = time.perf_counter()
    pb.build_table()
    t_table = time.perf_counter() - t0
    *_, ft = pb.roots(tree=True)
    bound = float(ft.min()) if len(ft) else math.inf
    return SearchProblem(graph, reduced, pb, bound, None, t_table, dict(pb.stats))


@float64
def discrete_embed(
    graph, reduced, weights=None, *, beam_width=None, hints=None, params: EmbeddingParams | None = None,
    return_final=False, augment=None, fallback=True, problem: SearchProblem | None = None,
    wanted: float | None = None,
) -> Embedding:  # fmt: skip
    """Embed the reduced skeleton into the sphere graph (Pinocchio's ``discreteEmbed``).

    Parameters
    ----------
    graph : rigjax.graph.Graph (normalized units).
    reduced : rigjax.skeleton.ReducedSkeleton.
    weights : (9,) discrete weights, default ``default_options().weights.discrete``.
    beam_width : int overriding ``params.beam_width``: 0 = the exact search within the budget
        ``params.exact_max_expansions`` (and ``params.exact_time_limit`` seconds when > 0) (the
        default), N > 0 = a layered beam of width N (a heuristic).
    hints : dict joint name -> (x, y, z) or ((x, y, z), radius), see :func:`candidate_sites`.
    params : :class:`rigjax.params.EmbeddingParams`, default ``default_options().embedding``.
    fallback : when a beam (``beam_width > 0``) finds nothing after dropping states, run the exact
        search within the budget, and when the exact search's budget ends with nothing, try wider
        beams (default); False raises EmbeddingError at once (for screening many frames or
        templates).
    return_final : also return the beam's last layer (for :func:`best_embeddings`).
    wanted : the exact search (``beam_width = 0``) looks only for a total below this (a caller that
        has one already): EmbeddingError when there is none (``report``-less: proved or budget).
    problem : a :func:`prepare_search` of this graph and skeleton (the same weights and hints; its
        table is reused). ``params`` then sets only the search (budget, seed beam, beam width).
    augment : optional (C, n) per-joint, per-sphere loss; the beam ranks states by penalty minus
        its sum (loss-augmented search). Needs ``beam_width > 0``.

    ``report["optimal"]`` is True when the result is proved to be of minimum penalty, False when
    the exact search's budget ran out first (the best found is returned, ``report["lower_bound"]``
    bounds the optimum from below), None for a beam that dropped states (not checked).
    ``report["stopped_by"]``: what ended the exact search, ``"proved"``, ``"expansions"`` (the
    budget) or ``"time"`` (the optional ``exact_time_limit``); None when only a beam ran.

    Raises :class:`rigjax.errors.EmbeddingError` (``joint``, ``best_penalty``) when nothing fits.
    """
    t_start = time.perf_counter()
    if problem is None:
        problem = prepare_search(graph, reduced, weights, beam_width=beam_width, hints=hints, params=params)
    elif problem.graph is not graph or problem.reduced is not reduced:
        raise ValueError("problem was prepared for another graph or skeleton")
    pb = problem.pb
    p = pb.params if params is None else params  # the search's own settings (budget, seed beam)
    beam_width = int(p.beam_width if beam_width is None else beam_width)
    if beam_width < 0:
        raise ValueError(f"beam_width must be >= 0, got {beam_width}")
    if problem.error is not None:
        raise problem.error
    pop = int(p.pop_batch)
    # Expansions decide; the time limit (0 = none, the default) is only a user's safety net.
    budget = dict(max_expansions=int(p.exact_max_expansions), time_limit=float(p.exact_time_limit) or None)
    t_table = problem.table_seconds
    pb.stats = dict(problem.table_stats)
    seed = int(p.exact_seed_beam)
    pad = next_pow2(max(pb.state_pad, beam_width, pop, seed), 8)
    if pad != pb.state_pad:  # a wider search than the problem was prepared for
        pb.state_pad = pad
        pb.warm()
    used_fallback: bool | str = False
    if augment is not None:
        augment = np.asarray(augment, dtype=np.float64)
        if beam_width <= 0:
            raise ValueError("a loss-augmented search (augment=...) needs beam_width > 0")
        if augment.shape != (pb.C, graph.n) or not np.all(np.isfinite(augment)):
            raise ValueError(f"augment must be a finite ({pb.C}, {graph.n}) array, got {augment.shape}")
    seed_penalty = None
    exact, exact_expanded = None, 0
    if beam_width > 0:
        res = _beam(pb, beam_width, augment)
        res.optimal = True if res.dropped == 0 else None  # a beam that dropped nothing is exhaustive
        if res.sites is None and res.dropped and fallback:
            used_fallback = True
            exact = _astar(pb, pop, **budget)
            exact_expanded = exact.expanded
            exact.dropped, exact.expanded = res.dropped, res.expanded + exact.expanded
            res = exact
    else:
        first = _beam(pb, seed) if seed > 0 else None
        if first is not None and first.sites is not None:
            seed_penalty = float(first.penalty)
        exact = res = _astar(pb, pop, first, wanted=wanted, **budget)
        exact_expanded = exact.expanded
        if first is not None:
            res.expanded += first.expanded
            if first.deepest > res.deepest:
                res.deepest, res.deepest_penalty = first.deepest, first.deepest_penalty
        if res.sites is None and not exact.optimal and fallback:
            # The budget ran out before any complete embedding: wider beams still find one fast
            # (an unproved answer, flagged as such, beats an error after the budget).
            for width in (64, 256, 1024):  # a few times the seed beam's default of 16
                wide = _beam(pb, width)
                res.expanded += wide.expanded
                if wide.sites is not None:
                    wide.optimal, wide.lower_bound, wide.expanded = False, exact.lower_bound, res.expanded
                    res, used_fallback = wide, f"beam{width}"
                    break
    if res.sites is None:
        if res.deepest <= 1:
            j = int(np.argmax(pb.hfloor)) if pb.C > 1 else 0
            best = 0.0
        else:
            j, best = res.deepest, res.deepest_penalty
        ran_out = exact is not None and not exact.optimal
        knob = "exact_time_limit" if ran_out and exact.stopped_by == "time" else "exact_max_expansions"
        why = (
            f" within the search budget ({exact.expanded} states, {exact.seconds:.2f} s, stopped by "
            f"{exact.stopped_by}; raise {knob})" if ran_out else ""
        )
        raise EmbeddingError(
            f"no embedding fits the budget {pb.budget:g}{why}: joint {pb.name(j)!r} could not be "
            f"placed (best partial penalty {best:.4g})",
            joint=pb.name(j),
            best_penalty=float(best),
        )
    sites = np.asarray(res.sites, dtype=np.int64)
    _, basis, _ = _score_sites(pb, sites)
    joints = split_paths(graph, reduced, sites)
    seconds = time.perf_counter() - t_start
    report = dict(
        expanded=res.expanded,
        scored=pb.stats["scored"],
        kernel_calls=pb.stats["kernel_calls"],
        seconds=seconds,
        search_seconds=seconds - pb.stats["compile_seconds"],
        compile_seconds=pb.stats["compile_seconds"],
        kernel_seconds=pb.stats["kernel_seconds"],
        table_seconds=t_table,
        beam_width=beam_width,
        beam_exhausted=bool(res.dropped > 0),
        dropped=int(res.dropped),
        fallback=used_fallback,
        optimal=res.optimal,
        stopped_by=exact.stopped_by if exact is not None else None,
        lower_bound=float(res.lower_bound) if exact is not None else None,
        seed_penalty=seed_penalty,
        exact_expanded=exact_expanded,
        exact_seconds=exact.seconds if exact is not None else 0.0,
        exact_cpu_seconds=exact.cpu_seconds if exact is not None else 0.0,
        n_spheres=graph.n,
        candidates=tuple(len(c) for c in pb.cands),
    )
    emb = Embedding(sites=sites, joints=joints, penalty=float(res.penalty), basis=basis, report=report)
    if return_final:
        return emb, res.final
    return emb


@float64
def best_embeddings(
    graph, reduced, k: int = 10, weights=None, *, beam_width=None, hints=None,
    params: EmbeddingParams | None = None, augment=None,
):  # fmt: skip
    """Up to ``k`` low-penalty complete embeddings: ``[(sites (C,), penalty), ...]`` ascending.

    The complete embeddings of a layered beam's last layer, of width ``max(k, beam_width)``
    (``beam_width`` default ``params.beam_width``, or ``params.exact_seed_beam`` when that is 0):
    the first is :func:`discrete_embed`'s answer with that beam; the others are the beam's
    runners-up, not a certified k-best list. For weight learning: embeddings that beat a ground
    truth's :func:`score_embedding` are margin violators. With ``augment`` (C, n) the beam is
    loss-augmented (see :func:`discrete_embed`) and the list is ordered by penalty minus
    augmentation; the penalties returned are the real ones.
    """
    p = default_options().embedding if params is None else params
    width = int(p.beam_width if beam_width is None else beam_width) or int(p.exact_seed_beam)
    emb, final = discrete_embed(
        graph, reduced, weights, beam_width=max(width, k), hints=hints, params=p, return_final=True,
        augment=augment,
    )
    if final is None:
        return [(emb.sites, emb.penalty)]
    sites, pens = final
    order = np.argsort(pens - _augment_sum(augment, sites, len(sites[0])), kind="stable")[:k]
    return [(np.asarray(sites[i], dtype=np.int64), float(pens[i])) for i in order]
