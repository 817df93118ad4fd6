"""Refinement time per dev mesh after compilation, and the compile time, against the original.

For test.obj, cheb.obj and Cosmic Blobs Model1..8 (human skeleton), starting from the original's
discrete embedding (``X_discrete.txt``), prints our refinement seconds (best of ``--repeat`` runs
after the first, which filters out other processes on a shared machine), the first call's seconds
(compile + run; a new medial-sample bucket or configuration compiles, the same one does not), CPU
seconds, solver steps and rounds, our final energy next to our energy at the original's refined
joints, the median distance to them, and the original's ``refine`` TIMING (one core).

    .venv/bin/python benchmarks/bench_refine.py [--repeat 3] [--meshes test Model1 ...]
        [--solvers lbfgs bfgs nonlinear_cg] [--batch] [--threads 1]

The persistent compilation cache stays off (it is opt-in) so compile times are real.
``--threads 1`` runs XLA single-threaded, like the original. ``--batch`` also times all meshes in one
vmapped ``refine_batch`` call.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import time
from pathlib import Path

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
REF = SHARED / "reference" / "pinocchio"
MESHES = ["test", "cheb"] + [f"Model{i}" for i in range(1, 9)]


def _args():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--repeat", type=int, default=3, help="timed runs after the first; the fastest is reported"
    )
    ap.add_argument("--meshes", nargs="*", default=MESHES)
    ap.add_argument(
        "--solvers", nargs="*", default=None, help="compare solvers (default: the configured one)"
    )
    ap.add_argument("--batch", action="store_true", help="also time one vmapped refine_batch over the meshes")
    ap.add_argument("--threads", type=int, default=0, help="1: single-threaded XLA (like the original)")
    return ap.parse_args()


def main() -> None:
    args = _args()
    if args.threads == 1:
        flags = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flags).strip()
    # Imported here, after XLA_FLAGS is set: XLA reads it once, when jax starts.
    import dataclasses

    import numpy as np

    import rigjax
    from rigjax import refine as R
    from rigjax.field import build_distance_field
    from rigjax.mesh import load_mesh
    from rigjax.params import default_options
    from rigjax.spheres import medial_samples

    if not SHARED.exists():
        raise SystemExit(f"needs {SHARED} (reference data)")
    skel = rigjax.load_skeleton("human")
    t, par, sym = skel.scaled_positions, skel.parents, skel.symmetric

    cases = {}
    for name in args.meshes:
        sub = "pinocchio_demo" if name in ("test", "cheb") else "cosmic_blobs"
        field = build_distance_field(load_mesh(SHARED / "corpus" / sub / f"{name}.obj"))
        medial = medial_samples(field).centres
        lines = (REF / f"{name}_discrete.txt").read_text().splitlines()
        j0 = np.array([[float(v) for v in ln.split()[2:5]] for ln in lines if ln.startswith("f ")])
        ref = np.loadtxt(REF / f"{name}_refined_normalized.txt")[:, 1:4]
        log = (REF / f"{name}_log.txt").read_text()
        timing = next(x for x in log.splitlines() if x.startswith("TIMING"))
        orig = dict(re.findall(r"(\w+)=([\d.]+)", timing))["refine"]
        cases[name] = (field, medial, j0, ref, float(orig))

    base = default_options().refine
    solvers = args.solvers or [base.solver]
    for solver in solvers:
        params = dataclasses.replace(base, solver=solver)
        print(f"solver={solver}")
        print(
            f"{'mesh':8} {'M':>6} {'first':>7} {'run':>7} {'cpu':>6} {'steps':>5} {'rnd':>3} "
            f"{'E':>8} {'E@orig':>8} {'median':>7} | {'original':>8} {'ratio':>6}"
        )
        ours, theirs = {}, {}
        for name, (field, medial, j0, ref, orig) in cases.items():
            t0 = time.perf_counter()
            out, rep = R.refine_embedding(j0, skel, field, medial, params=params)
            first = time.perf_counter() - t0
            best, cpu = None, None
            for _ in range(max(1, args.repeat)):
                c0, t0 = time.process_time(), time.perf_counter()
                out, rep = R.refine_embedding(j0, skel, field, medial, params=params)
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                best = dt if best is None else min(best, dt)
                cpu = dc if cpu is None else min(cpu, dc)
            e_orig = float(R.refinement_energy(ref, t, par, sym, field, R.pad_medial(medial), params=params))
            med = float(np.median(np.linalg.norm(out - ref, axis=1)))
            ours[name], theirs[name] = best, orig
            print(
                f"{name:8} {len(medial):6d} {first:7.2f} {best:7.3f} {cpu:6.2f} {rep['steps']:5d} "
                f"{rep['rounds']:3d} {rep['energy_final']:8.3f} {e_orig:8.3f} {med:7.4f} | "
                f"{orig:8.3f} {best / orig:6.2f}"
            )
            sys.stdout.flush()
        mo, mr = statistics.median(ours.values()), statistics.median(theirs.values())
        print(f"median over {len(ours)} meshes: ours {mo:.3f} s, original {mr:.3f} s ({mo / mr:.2f}x)")

    if args.batch:
        names = list(cases)
        j0s = [cases[n][2] for n in names]
        fields = [cases[n][0] for n in names]
        meds = [cases[n][1] for n in names]
        t0 = time.perf_counter()
        R.refine_batch(j0s, skel, fields, meds)
        first = time.perf_counter() - t0
        best = None
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            out, reps = R.refine_batch(j0s, skel, fields, meds)
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        total_orig = sum(cases[n][4] for n in names)
        print(
            f"refine_batch over {len(names)} meshes: first {first:.2f} s, run {best:.3f} s "
            f"({best / len(names):.3f} s per mesh; original {total_orig:.3f} s in all)"
        )


if __name__ == "__main__":
    main()
