"""Bone-heat time and agreement per dev reference mesh, next to the original's ``attach`` time.

For each mesh of ``[dev] reference`` (configs/splits.toml): load it, skin it with the original's
own skeleton (``X_skeleton.out``, input coordinates -> normalized), and print our seconds (best of
``--repeat``) with the phases, the original's ``attach`` from the TIMING line of ``X_log.txt``
(one core of this machine class), and the agreement with ``X_attachment.out`` (mean per-vertex L1,
share of vertices with the same dominant bone).

    python benchmarks/bench_skin.py                 # all ten, exact libigl distance
    python benchmarks/bench_skin.py test Model1 --field octree   # the project's DistanceField

Needs ../shared (reference outputs and meshes); exits with a message when it is absent.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

import rigjax  # noqa: F401  (float64)
from rigjax._config import splits
from rigjax.io.pinocchio import read_attachment_out, read_skeleton_out
from rigjax.mesh import load_mesh
from rigjax.skin import bone_heat

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
REF = SHARED / "reference" / "pinocchio"


def original_attach_seconds(name: str) -> float | None:
    """The ``attach=`` value of the TIMING line of ``X_log.txt`` (seconds), or None."""
    log = REF / f"{name}_log.txt"
    if not log.exists():
        return None
    m = re.search(r"^TIMING .*\battach=([0-9.eE+-]+)", log.read_text(), re.MULTILINE)
    return float(m.group(1)) if m else None


def mesh_path(name: str) -> Path:
    for rel in splits()["dev"]["meshes"]:
        if Path(rel).stem == name:
            return SHARED / "corpus" / rel
    raise SystemExit(f"{name}: not a dev mesh of configs/splits.toml")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="reference names (default: [dev] reference)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per mesh; the best is reported")
    ap.add_argument("--field", choices=["exact", "octree"], default="exact")
    args = ap.parse_args(argv)
    if not REF.exists():
        print(f"needs {REF} (reference data not present)", file=sys.stderr)
        return 1
    names = args.names or splits()["dev"]["reference"]
    head = ("mesh", "V", "ours s", "orig s", "ratio", "L1", "dom")
    print("{:8s} {:>6s} {:>7s} {:>7s} {:>6s} {:>7s} {:>6s}  phases (s)".format(*head))
    for name in names:
        mesh = load_mesh(mesh_path(name))
        joints, parents = read_skeleton_out(REF / f"{name}_skeleton.out")
        W_ref = read_attachment_out(REF / f"{name}_attachment.out")
        jn = mesh.to_normalized(joints)
        field = None
        if args.field == "octree":
            from rigjax.field import build_distance_field

            t = time.perf_counter()
            field = build_distance_field(mesh)
            print(f"  ({name}: octree field built in {time.perf_counter() - t:.2f} s, not counted)")
        best, rep, W = np.inf, None, None
        for _ in range(max(1, args.repeat)):
            t = time.perf_counter()
            W_i, rep_i = bone_heat(mesh, jn, parents, field=field)
            if (dt := time.perf_counter() - t) < best:
                best, W, rep = dt, W_i, rep_i
        orig = original_attach_seconds(name)
        l1 = np.abs(W - W_ref).sum(axis=1).mean()
        dom = (W.argmax(1) == W_ref.argmax(1)).mean()
        phases = " ".join(f"{k}={v:.3f}" for k, v in rep["seconds"].items() if k != "total")
        ratio = f"{best / orig:6.2f}" if orig else "     -"
        orig_s = f"{orig:7.3f}" if orig is not None else "      -"
        print(f"{name:8s} {mesh.n_vertices:6d} {best:7.3f} {orig_s} {ratio} {l1:7.4f} {dom:6.4f}  {phases}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
