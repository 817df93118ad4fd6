"""Orientation screening with and without its bound pruning: the same outcome, in less time.

``rigjax.orient.orient`` and ``frame_check`` leave a frame unscreened (and a dead frame unrescued)
when its search's lower bound shows it cannot beat what it would have to. This runs both on dev
meshes (the mesh as given, each template of ``--templates``): once as shipped, once with every
frame screened and every rescue unbounded (the behaviour before the pruning), and prints per mesh
and template whether the outcomes are identical (orient: frame, penalty, 180-degree partner and its
penalty, front score, axis runner-up penalty, the chosen embedding's sites; frame_check: front
score, axis gap, flip penalty), the frames screened, and both times. Dev data only (test meshes
are refused).

    .venv/bin/python benchmarks/bench_orient_prune.py [--meshes cosmic_blobs/Model1.obj ...]
        [--templates human quadruped]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from rigjax import orient as O
from rigjax._config import splits
from rigjax._x64 import float64
from rigjax.mesh import load_mesh
from rigjax.params import default_options
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"


def dev_meshes() -> list[str]:
    """The Cosmic Blobs of the dev split and every ``rigged_more/`` character (dev)."""
    dev = [m for m in splits()["dev"]["meshes"] if m.startswith("cosmic_blobs/")]
    more = sorted(str(p.relative_to(CORPUS)) for p in (CORPUS / "rigged_more").glob("*/*.bind.obj"))
    return dev + more


def check_dev(rel: str) -> None:
    test = splits()["test"]
    if rel in test["meshes"] or any(rel.startswith(f"{c}/") for c in test["corpora"]):
        sys.exit(f"{rel}: a test-split mesh; this benchmark runs on dev data only")


def _screen_all(frames, reduced, weights, params, embed_params, needed):
    for f in frames:
        O._run_screen(f, reduced, weights, params, embed_params)


_SCREEN, _RESCUE = O._screen_until, O._rescue_dead


def _rescue_unbounded(frames, reduced, weights, params, embed_params, budget, below=np.inf, needed=None):
    return _RESCUE(frames, reduced, weights, params, embed_params, budget, below=below)


def outcome(graph, red, V, w, opts) -> tuple[tuple, int, float]:
    """(the compared values, frames screened by orient, seconds of orient + frame_check)."""
    t0 = time.perf_counter()
    try:
        r = O.orient(graph, red, V, w, params=opts.orient, embed_params=opts.embedding)
        a = (np.round(r.R, 9).tobytes(), r.penalty, np.round(r.runner_up, 9).tobytes(), r.runner_up_penalty,
             r.front_score, r.axis_runner_up_penalty, tuple(r.embedding.sites.tolist()))
        n = len(r.candidates)
    except Exception as e:  # noqa: BLE001 (an error is an outcome too)
        a, n = (type(e).__name__, str(e)), 0
    try:
        c = O.frame_check(graph, red, V, w, params=opts.orient, embed_params=opts.embedding)
        b = (c["front_score"], c["axis_gap"], c["flip_penalty"])
    except Exception as e:  # noqa: BLE001
        b = (type(e).__name__, str(e))
    return a + b, n, time.perf_counter() - t0


def same(x: tuple, y: tuple) -> bool:
    return len(x) == len(y) and all(
        (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b)) or a == b
        for a, b in zip(x, y)
    )


@float64
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--meshes", nargs="*", help="paths under ../shared/corpus (default: the dev meshes)")
    ap.add_argument("--templates", nargs="*", default=["human", "quadruped"])
    args = ap.parse_args()
    meshes = args.meshes or dev_meshes()
    for rel in meshes:
        check_dev(rel)
    opts = default_options()
    w = np.asarray(opts.weights.discrete)
    print(f"{'mesh':44} {'template':9} {'same':>5} {'frames':>6} {'pruned s':>8} {'all s':>7}")
    first = load_mesh(CORPUS / meshes[0], params=opts.normalize)  # compile once, untimed
    g0 = discretize(first, field=opts.field, medial=opts.medial, spheres=opts.spheres).graph
    for t in args.templates:
        outcome(g0, reduce_skeleton(load_skeleton(t, params=opts.skeleton)), first.vertices, w, opts)
    n_same = n = 0
    t_pruned = t_all = 0.0
    for rel in meshes:
        m = load_mesh(CORPUS / rel, params=opts.normalize)
        disc = discretize(m, field=opts.field, medial=opts.medial, spheres=opts.spheres)
        for t in args.templates:
            red = reduce_skeleton(load_skeleton(t, params=opts.skeleton))
            runs = {}
            for mode in ("pruned", "all") if n % 2 == 0 else ("all", "pruned"):  # alternate who goes first
                if mode == "all":
                    O._screen_until, O._rescue_dead = _screen_all, _rescue_unbounded
                try:
                    runs[mode] = outcome(disc.graph, red, m.vertices, w, opts)
                finally:
                    O._screen_until, O._rescue_dead = _SCREEN, _RESCUE
            (a, frames, ta), (b, _, tb) = runs["pruned"], runs["all"]
            ok = same(a, b)
            n_same += ok
            n += 1
            t_pruned += ta
            t_all += tb
            print(f"{rel[-44:]:44} {t:9} {'yes' if ok else 'NO':>5} {frames:6d} {ta:8.2f} {tb:7.2f}",
                  flush=True)
    print(f"-> identical {n_same}/{n}; orient + frame_check {t_pruned:.1f} s pruned, {t_all:.1f} s screening "
          f"every frame ({t_all / max(t_pruned, 1e-9):.2f}x)")


if __name__ == "__main__":
    main()
