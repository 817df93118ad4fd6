"""End-to-end rigging time per dev reference mesh: cold (fresh process) and warm, vs the original.

Cold runs ``rigjax rig`` in a fresh process (the persistent compilation cache is allowed and is
warmed by a first untimed process per mesh unless ``--no-cache``); warm rigs the same mesh a
second time in one process. The original's ``total`` comes from ``X_log.txt`` (TIMING line).

    python benchmarks/bench_end_to_end.py [--meshes test Model1 ...] [--no-cache]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
REF = SHARED / "reference" / "pinocchio"
MESHES = {"test": "pinocchio_demo/test.obj", "cheb": "pinocchio_demo/cheb.obj"}
MESHES.update({f"Model{i}": f"cosmic_blobs/Model{i}.obj" for i in range(1, 9)})


def original_total(name: str) -> float:
    m = re.search(r"total=([\d.]+)", (REF / f"{name}_log.txt").read_text())
    return float(m.group(1))


def cold(mesh: Path, env: dict) -> tuple[float, float]:
    """(wall seconds of a fresh `rigjax rig` process, its report's total)."""
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "rigjax.cli", "rig", str(mesh), "--out", d, "-q"],
            check=True, env=env,
        )
        wall = time.perf_counter() - t
        total = json.loads((Path(d) / "report.json").read_text())["timings"]["total"]
    return wall, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--meshes", nargs="*", default=list(MESHES))
    ap.add_argument("--no-cache", action="store_true", help="cold runs without the compilation cache")
    args = ap.parse_args()
    if not SHARED.exists():
        sys.exit("needs ../shared (reference meshes and logs)")
    env = dict(os.environ)
    if args.no_cache:
        env["RIGJAX_NO_CACHE"] = "1"
    from rigjax.pipeline import rig

    rows = []
    print(f"{'mesh':8s} {'cold wall':>10s} {'cold total':>10s} {'warm':>8s} {'original':>9s} "
          f"{'warm/orig':>9s} {'cold/orig':>9s}")
    for name in args.meshes:
        mesh = SHARED / "corpus" / MESHES[name]
        if not args.no_cache:
            cold(mesh, env)  # fills the persistent cache
        wall, total = cold(mesh, env)
        rig(mesh)  # compile in this process
        t = time.perf_counter()
        rig(mesh)
        warm = time.perf_counter() - t
        orig = original_total(name)
        rows.append((name, wall, total, warm, orig))
        print(f"{name:8s} {wall:10.2f} {total:10.2f} {warm:8.2f} {orig:9.2f} {warm / orig:9.2f} "
              f"{wall / orig:9.2f}", flush=True)
    blobs = [r for r in rows if r[0].startswith("Model")]
    if blobs:
        med = lambda k: statistics.median(r[k] for r in blobs)  # noqa: E731
        print(f"Cosmic Blobs medians: cold wall {med(1):.2f} s, warm {med(3):.2f} s, "
              f"original {med(4):.2f} s; warm/orig {med(3) / med(4):.2f}, cold/orig {med(1) / med(4):.2f}")


if __name__ == "__main__":
    main()
