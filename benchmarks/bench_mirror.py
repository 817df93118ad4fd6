"""How often the mirror plane is right, and what its residual says (``[orient] mirror_*``).

For the dev characters of ``bench_trust_e2e`` (upright, then in its K random frames: one of the 24
axis frames after a yaw in +-20 degrees, the same seeds) and the dev Cosmic Blobs (upright, posed):
:func:`rigjax.orient.mirror_plane` of the normalized mesh, the angle between its normal and the
true left/right axis, its residual, the snap it would make and the time. The summary gives the
residuals of right planes (< 2 degrees) and of wrong ones, and how many a threshold keeps.

    .venv/bin/python benchmarks/bench_mirror.py [--k 2] [--seed 3]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from bench_trust_e2e import CORPUS, blobs, characters, random_frames  # benchmarks/ is sys.path[0]

from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.orient import mirror_plane, snap_to_axis
from rigjax.params import default_options


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, default=2, help="random frames per character (default 2)")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    if not CORPUS.is_dir():
        print("needs ../shared/corpus", file=sys.stderr)
        return 2
    opts = default_options()
    cases = []  # (name, vertices as given, faces, true left/right axis)
    for ch in characters("dev"):
        m = load_mesh(ch.path, params=opts.normalize)
        V_up = m.input_vertices @ ch.R_up.T
        for j, M in enumerate([np.eye(3), *random_frames(ch.name, args.seed, args.k)]):
            cases.append((f"{ch.name}{'' if j == 0 else f' #{j}'}", V_up @ M.T, m.faces, M[:, 0]))
    for p in blobs("dev"):
        m = load_mesh(p, params=opts.normalize)
        cases.append((p.stem, m.input_vertices, m.faces, np.array([1.0, 0.0, 0.0])))
    rows = []
    print(f"{'mesh':40s} {'error':>7s} {'residual':>9s} {'snap':>6s} {'s':>5s}")
    for name, V, F, lateral in cases:
        mm = mesh_from_arrays(V, F, params=opts.normalize)
        t0 = time.perf_counter()
        mp = mirror_plane(mm.vertices, mm.faces, params=opts.orient)
        dt = time.perf_counter() - t0
        err = float(np.degrees(np.arccos(min(1.0, abs(mp.normal @ lateral)))))
        snap = snap_to_axis(mp.normal)[1]
        rows.append((name, err, mp.residual, dt))
        print(f"{name:40s} {err:7.2f} {mp.residual:9.4f} {snap:6.1f} {dt:5.2f}", flush=True)
    err = np.array([r[1] for r in rows])
    res = np.array([r[2] for r in rows])
    thr = opts.orient.mirror_max_residual
    right = err < 2.0
    print(f"\n{len(rows)} meshes: right plane (< 2 deg) {right.sum()}, residuals "
          f"{res[right].min():.4f}-{res[right].max():.4f}; wrong {(~right).sum()}"
          + (f", residuals {res[~right].min():.4f}-{res[~right].max():.4f}" if (~right).any() else ""))
    clear = res <= thr
    print(f"mirror_max_residual {thr}: clear {clear.sum()}, of them wrong {(clear & ~right).sum()}; "
          f"largest error of a clear plane {err[clear].max() if clear.any() else float('nan'):.2f} deg; "
          f"median time {np.median([r[3] for r in rows]):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
