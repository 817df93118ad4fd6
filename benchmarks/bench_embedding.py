"""Discrete embedding time per dev reference mesh against the original, and what compiles when.

On the original's own sphere graphs (``../shared/reference/pinocchio/X_spheres.txt`` and
``X_graph_edges.txt``, human skeleton), for test, cheb and Cosmic Blobs Model1..8 in that order,
in one process:

- ``first``: the first call on the mesh (wall seconds), ``compile``: the part of it spent in calls
  that compiled a kernel, ``new``: how many kernels it compiled (the three kernels' jit cache
  sizes), so a mesh whose sphere count falls in an already seen bucket shows ``new = 0``;
- ``beam`` / ``exact``: best of ``--repeat`` later calls (wall seconds, everything from the graph
  to the embedding: padding, candidate sites, the single-joint table, the search, path splitting)
  with a width-16 beam and with the default exact search (``beam_width=0``, proved optimal within
  the budget), and the CPU seconds of the beam call (XLA may use both cores);
- the original's ``discrete`` time (one core) from ``X_log.txt``, and whether our embedding is the
  original's (``c`` lines of ``X_discrete.txt``) and the exact one.

The persistent XLA cache is off unless ``--persistent-cache``, so ``compile`` is the real
in-process compile time.

    .venv/bin/python benchmarks/bench_embedding.py [--repeat 5] [--meshes test Model1 ...]
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from rigjax import penalties as P
from rigjax import search
from rigjax._cache import enable_compilation_cache
from rigjax.geometry import next_pow2
from rigjax.graph import graph_from_edges
from rigjax.params import default_options
from rigjax.skeleton import load_skeleton, reduce_skeleton

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
REF = SHARED / "reference" / "pinocchio"
MESHES = ["test", "cheb"] + [f"Model{i}" for i in range(1, 9)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="warm runs per mesh; the fastest is reported")
    ap.add_argument("--meshes", nargs="*", default=MESHES)
    ap.add_argument("--persistent-cache", action="store_true", help="keep rigjax's on-disk XLA cache")
    args = ap.parse_args()
    if not REF.exists():
        raise SystemExit(f"needs {REF} (reference data)")
    if args.persistent_cache:
        enable_compilation_cache()
    red = reduce_skeleton(load_skeleton("human"))


    head = (
        f"{'mesh':7} {'n':>4} {'N':>4} {'first':>6} {'compile':>7} {'new':>3} {'cache':>7} | "
        f"{'beam':>7} {'cpu':>6} {'exact':>7} | {'orig':>6} {'ratio':>5} | same-as-orig beam=exact expanded"
    )
    print(head)
    rows = []
    for name in args.meshes:
        S = np.loadtxt(REF / f"{name}_spheres.txt")
        E = np.loadtxt(REF / f"{name}_graph_edges.txt", dtype=int)
        c = {}
        for line in open(REF / f"{name}_discrete.txt"):
            t = line.split()
            if t and t[0] == "c":
                c[int(t[1])] = int(t[2])
        ref_sites = np.array([c[i] for i in sorted(c)])
        log = (REF / f"{name}_log.txt").read_text()
        timing = next(x for x in log.splitlines() if x.startswith("TIMING"))
        orig = float(re.search(r"discrete=([\d.]+)", timing).group(1))

        g = graph_from_edges(S[:, :3], S[:, 3], E)
        before = P.kernel_cache_size()
        t0 = time.perf_counter()
        e = search.discrete_embed(g, red, beam_width=16)
        first = time.perf_counter() - t0
        compile_s = e.report["compile_seconds"]
        search.discrete_embed(g, red)  # compile the exact search's shapes too
        new = P.kernel_cache_size() - before

        def best(g=g, **kw):
            out, cpu, emb = np.inf, np.inf, None
            for _ in range(max(1, args.repeat)):
                c0, t1 = time.process_time(), time.perf_counter()
                emb = search.discrete_embed(g, red, **kw)
                dt, dc = time.perf_counter() - t1, time.process_time() - c0
                if dt < out:
                    out, cpu = dt, dc
            return out, cpu, emb

        tb, cb, eb = best(beam_width=16)
        te, _, ee = best()
        same = bool(np.array_equal(eb.sites, ref_sites))
        agree = bool(np.array_equal(eb.sites, ee.sites))
        rows.append((name, tb, te, orig, same, agree))
        print(
            f"{name:7} {g.n:4d} {next_pow2(g.n, 32):4d} {first:6.2f} {compile_s:7.2f} {new:3d} "
            f"{P.kernel_cache_size():>7} | {tb:7.4f} {cb:6.3f} {te:7.4f} | {orig:6.3f} {tb / orig:5.2f} | "
            f"{same!s:5} {agree!s:5} {eb.report['expanded']}/{ee.report['expanded']}",
            flush=True,
        )
    blobs = [r for r in rows if r[0].startswith("Model")]
    if blobs:
        print(
            f"Cosmic Blobs: median beam {statistics.median(r[1] for r in blobs):.4f} s, "
            f"exact {statistics.median(r[2] for r in blobs):.4f} s, "
            f"original {statistics.median(r[3] for r in blobs):.4f} s; "
            f"beam no slower than the original on {sum(r[1] <= r[3] for r in blobs)}/{len(blobs)}, "
            f"same embedding as the original {sum(r[4] for r in rows)}/{len(rows)}, "
            f"beam = exact {sum(r[5] for r in rows)}/{len(rows)}"
        )
    p = default_options().embedding
    print(
        f"default beam_width {p.beam_width} (0: exact, budget {p.exact_max_expansions} expansions / "
        f"{p.exact_time_limit:g} s); python {sys.version.split()[0]}"
    )


if __name__ == "__main__":
    main()
