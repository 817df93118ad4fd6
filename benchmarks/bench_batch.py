"""Many characters: where batching pays, and the batch commands against the original.

1. ``refine``: the refinement of ``--characters`` procedural bipeds (``make_biped`` seeds 0..N-1),
   from their discrete embeddings, three ways after compilation: a loop of ``refine_embedding``, one
   vmapped ``refine_batch``, and a spawned process pool of ``--jobs`` workers (the batch command's
   default for characters). Best of ``--repeat``.
2. ``rig``: one ``rigjax rig Model9.obj ... Model16.obj --out DIR`` command (the 8 held-out Cosmic
   Blobs models; a speed measurement, not an accuracy one), wall time against the summed process
   times of the original's 8 runs (``reference/pinocchio/timings-2026-12-15.txt``: total + 0.15 s).
3. ``eval``: ``rigjax eval --split dev`` (the dev models of ``rigged/`` and the hand-mapped
   ``rigged_more/`` characters) on a LocalCluster of 1 and of 2 workers.

    .venv/bin/python benchmarks/bench_batch.py [--only refine rig eval] [--jobs 2] [--characters 4]

Both commands run as subprocesses with the persistent compilation cache as the command line has
it (on; a first run fills it: pass ``--warm`` to run each once before timing). Each prints its
CPU seconds and the load average around it: the machine is shared, and the wall clock of two
workers says little when others keep a core busy.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import jax
import numpy as np

from rigjax import enable_compilation_cache
from rigjax.params import default_options
from rigjax.procedural import make_biped
from rigjax.refine import refine_batch, refine_embedding
from rigjax.search import discrete_embed
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("RIGJAX_SHARED") or ROOT.parent / "shared")
BLOBS = [SHARED / "corpus" / "cosmic_blobs" / f"Model{i}.obj" for i in range(9, 17)]
TIMINGS = SHARED / "reference" / "pinocchio" / "timings-2026-12-15.txt"
RIGJAX = [str(Path(sys.executable).parent / "rigjax")]


def _args():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=["refine", "rig", "eval"], choices=["refine", "rig", "eval"])
    ap.add_argument("--jobs", type=int, default=2, help="workers of the pool (default 2)")
    ap.add_argument("--characters", type=int, default=4, help="procedural bipeds for the refine timing")
    ap.add_argument("--repeat", type=int, default=2, help="timed refine runs; the fastest is kept")
    ap.add_argument("--warm", action="store_true", help="run each command once before timing it")
    return ap.parse_args()


# ------------------------------------------------------------------------------------ refine


def _refine_problem(seed: int):
    """(joints0 (J, 3), field, medial (M, 3)) of a procedural biped, from its discrete embedding."""
    mesh = make_biped(seed=seed).to_mesh()
    disc = discretize(mesh)
    skel = load_skeleton("human")
    emb = discrete_embed(disc.graph, reduce_skeleton(skel), np.asarray(default_options().weights.discrete))
    return np.asarray(emb.joints), disc.field, np.asarray(disc.medial.centres)


def _refine_one(problem):
    """A pool task: one refinement (its worker compiles once, then reuses it)."""
    j0, field, medial = problem
    return refine_embedding(j0, load_skeleton("human"), field, medial)[0]


def _worker_init():
    enable_compilation_cache()


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_refine(n: int, jobs: int, repeat: int) -> None:
    enable_compilation_cache()
    skel = load_skeleton("human")
    problems = [_refine_problem(s) for s in range(n)]
    j0s, fields, meds = zip(*problems)

    def loop():
        for j0, f, m in problems:
            refine_embedding(j0, skel, f, m)

    def vmapped():
        refine_batch(list(j0s), skel, list(fields), list(meds))

    loop()  # compile every medial bucket once
    t_loop = _best(loop, repeat)
    t0 = time.perf_counter()
    vmapped()
    first_vmap = time.perf_counter() - t0
    t_vmap = _best(vmapped, repeat)
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn"), initializer=_worker_init) as ex:
        # numpy leaves: a pickled JAX array comes back int32 in a process without x64
        sent = [(j0, jax.tree_util.tree_map(np.asarray, f), m) for j0, f, m in problems]
        list(ex.map(_refine_one, sent * jobs))  # every worker warm
        t_pool = _best(lambda: list(ex.map(_refine_one, sent)), repeat)
    print(f"refine of {n} procedural bipeds, after compilation (best of {repeat}):")
    print(f"  loop of refine_embedding    {t_loop:7.3f} s")
    print(f"  vmapped refine_batch        {t_vmap:7.3f} s  ({t_vmap / t_loop:.2f}x the loop; "
          f"first call {first_vmap:.1f} s with its compilation)")
    print(f"  process pool, {jobs} workers   {t_pool:7.3f} s  ({t_pool / t_loop:.2f}x the loop)")
    sys.stdout.flush()


# ------------------------------------------------------------------------------------ commands


def _run(cmd: list[str]) -> tuple[float, int]:
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    return time.perf_counter() - t0, rc


def _timed(cmd: list[str]) -> tuple[float, int, float, str]:
    """(wall s, exit code, CPU s of the command and its reaped descendants, load averages around it):
    on a shared machine the CPU seconds say what the wall clock cannot (others' load)."""
    r0, l0 = resource.getrusage(resource.RUSAGE_CHILDREN), os.getloadavg()[0]
    wall, rc = _run(cmd)
    r1, l1 = resource.getrusage(resource.RUSAGE_CHILDREN), os.getloadavg()[0]
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, rc, cpu, f"load {l0:.1f} -> {l1:.1f}"


def _original_seconds(names: list[str]) -> float:
    total = {}
    for line in TIMINGS.read_text().splitlines():
        m = re.match(r"(\S+) TIMING .*total=([\d.]+)", line)
        if m:
            total[m.group(1)] = float(m.group(2))
    return sum(total[n] + 0.15 for n in names)  # process wall is about total + 0.15 s (the file says)


def bench_rig(jobs: int, warm: bool) -> None:
    missing = [p for p in BLOBS if not p.exists()]
    if missing:
        print(f"rig: needs {missing[0]}")
        return
    orig = _original_seconds([p.stem for p in BLOBS])
    with tempfile.TemporaryDirectory() as tmp:
        cmd = RIGJAX + ["rig", *map(str, BLOBS), "--jobs", str(jobs), "-q"]
        if warm:
            _run(cmd + ["--out", f"{tmp}/warm"])
        wall, rc, cpu, load = _timed(cmd + ["--out", f"{tmp}/out"])
    print(f"rigjax rig Model9..16 --jobs {jobs}: {wall:.1f} s wall (exit {rc}), {cpu:.1f} CPU s, {load}; "
          f"the original's 8 runs {orig:.1f} s: {wall / orig:.2f}x (goal <= 0.5x)")
    sys.stdout.flush()


def _statuses(rows_path: Path) -> str:
    """``N models: a ok, b skipped, c failed`` of an eval table (JSON lines)."""
    rows = [json.loads(ln) for ln in rows_path.read_text().splitlines()] if rows_path.exists() else []
    st = [str(r.get("status", "")) for r in rows]
    ok, skipped = st.count("ok"), sum(s.startswith("skipped") for s in st)
    return f"{len(rows)} models: {ok} ok, {skipped} skipped, {len(rows) - ok - skipped} failed"


def bench_eval(warm: bool) -> None:
    """``rigjax eval --split dev`` (the dev models of ``rigged/`` and the hand-mapped ``rigged_more/``,
    :func:`rigjax.evaluate.split_models`) on a LocalCluster of 1, then 2 workers."""
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (1, 2):
            cmd = RIGJAX + ["eval", "--split", "dev", "--scheduler", f"local:{n}"]
            if warm:  # each worker count once before timing it
                _run(cmd)
            rows = Path(tmp) / f"rows{n}.jsonl"
            times[n], rc, cpu, load = _timed(cmd + ["--out", str(rows)])
            print(f"rigjax eval --split dev --scheduler local:{n}: {times[n]:.1f} s (exit {rc}), "
                  f"{cpu:.1f} CPU s, {load}; {_statuses(rows)}")
            sys.stdout.flush()
    print(f"  speed-up with 2 workers: {times[1] / times[2]:.2f}x (goal >= 1.7x)")


def main() -> None:
    args = _args()
    if "refine" in args.only:
        bench_refine(args.characters, args.jobs, args.repeat)
    if "rig" in args.only:
        bench_rig(args.jobs, args.warm)
    if "eval" in args.only:
        bench_eval(args.warm)


if __name__ == "__main__":
    main()
