"""Discretization time per stage (distance field, medial samples, packing, graph) against the original.

For test.obj, cheb.obj and Cosmic Blobs Model1..8, prints our seconds per stage (wall clock, best of
``--repeat`` runs, which filters out other processes on a shared machine), our total CPU seconds,
and the original's ``TIMING`` (distfield + medial + pack + graph, one core) from
``../shared/reference/pinocchio/X_log.txt``; then the medians over the Cosmic Blobs models.

    /work/venv/bin/python benchmarks/bench_discretization.py [--repeat 3] [--meshes test Model1 ...]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import time
from pathlib import Path

import rigjax  # noqa: F401  (float64)
from rigjax.mesh import load_mesh
from rigjax.spheres import discretize

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
STAGES = ("distfield", "medial", "pack", "graph")
MESHES = ["test", "cheb"] + [f"Model{i}" for i in range(1, 9)]


def _mesh_path(name: str) -> Path:
    sub = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
    return SHARED / "corpus" / sub / f"{name}.obj"


def _original(name: str) -> tuple[dict[str, float], dict[str, int]]:
    log = (SHARED / "reference" / "pinocchio" / f"{name}_log.txt").read_text()
    timing = next(x for x in log.splitlines() if x.startswith("TIMING"))
    stats = next(x for x in log.splitlines() if x.startswith("STATS"))
    t = {k: float(v) for k, v in re.findall(r"(\w+)=([\d.]+)", timing)}
    s = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", stats)}
    return t, s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per mesh; the fastest is reported")
    ap.add_argument("--meshes", nargs="*", default=MESHES)
    args = ap.parse_args()
    if not SHARED.exists():
        raise SystemExit(f"needs {SHARED} (reference data)")
    head = " ".join(f"{s:>9}" for s in STAGES)
    cols = f"{'total':>7} {'cpu':>6} | {'original':>8} {'ratio':>6}"
    # Other processes on a shared machine slow every stage: say how busy it was.
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
    print(f"{'mesh':8} {head} {cols} | nodes, medial, spheres (ours/original)")
    ours_tot, orig_tot = {}, {}
    for name in args.meshes:
        mesh = load_mesh(_mesh_path(name))
        best, best_cpu, disc = None, None, None
        for _ in range(max(1, args.repeat)):
            c0 = time.process_time()
            d = discretize(mesh)
            cpu = time.process_time() - c0
            if best is None or sum(d.timings.values()) < sum(best.values()):
                best, disc = d.timings, d
            best_cpu = cpu if best_cpu is None else min(best_cpu, cpu)
        t_orig, s_orig = _original(name)
        total = sum(best[s] for s in STAGES)
        orig = sum(t_orig[s] for s in STAGES)
        ours_tot[name], orig_tot[name] = total, orig
        c = disc.counts
        print(
            f"{name:8} " + " ".join(f"{best[s]:9.3f}" for s in STAGES) + f" {total:7.3f} {best_cpu:6.2f} | "
            f"{orig:8.3f} {total / orig:6.2f} | {c['octree_nodes']}/{s_orig['octree_nodes']} "
            f"{c['medial']}/{s_orig['medial']} {c['spheres']}/{s_orig['spheres']}"
        )
    models = [n for n in ours_tot if n.startswith("Model")]
    if models:
        mo = statistics.median(ours_tot[n] for n in models)
        mr = statistics.median(orig_tot[n] for n in models)
        n = len(models)
        print(f"median over {n} Cosmic Blobs models: ours {mo:.3f} s, original {mr:.3f} s ({mo / mr:.2f}x)")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
