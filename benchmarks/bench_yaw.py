"""The orientation search's yaw step on dev (issue 10): is a yawed frame worth taking?

For every dev character of the trust benchmark (upright, frame given) and the dev Cosmic Blobs,
the screening penalty of its template is computed at yaws -40..40 (step 5) and their 180-degree
partners, on one discretization (the sphere graph is rotated, as :func:`rigjax.orient.orient` does).
Then the orientation's yaw decision is simulated for true yaws -20..20 (step 5): the pair among
``[orient] yaw_degrees`` (and 0) with the lowest penalty wins, a yawed one only if it beats the
unyawed one by ``yaw_margin``. Printed per margin: how often the discrete head/hand/foot joints
stay within 5% of the bbox diagonal of the upright frame's ("like upright") and the mean residual
yaw.

    python benchmarks/bench_yaw.py [--json cache.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from bench_trust_e2e import CORPUS, characters

from rigjax._config import splits
from rigjax._x64 import float64
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.orient import _rescue_dead, _screen, rotate_points, yaw
from rigjax.params import default_options
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize

ENDS = {"human": ("head", "lhand", "rhand", "lfoot", "rfoot"),
        "quadruped": ("head", "lffoot", "rffoot", "lhfoot", "rhfoot")}
ANGLES = range(-40, 41, 5)
THETAS = range(-20, 21, 5)
MARGINS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3, 1.0 - 1e-9)


@float64
def landscape(path, fam, R, opts) -> dict:
    m0 = load_mesh(path, params=opts.normalize)
    m = mesh_from_arrays(m0.input_vertices @ R.T, m0.faces, source=str(path), params=opts.normalize)
    disc = discretize(m, field=opts.field, medial=opts.medial, spheres=opts.spheres)
    red = reduce_skeleton(load_skeleton("human" if fam == "human" else "quadruped", params=opts.skeleton))
    w = np.asarray(opts.weights.discrete)
    rows = {}
    for a in ANGLES:
        for base in (0, 180):
            Q = yaw(a + base)
            f = _screen(disc.graph, red, w, Q, None, opts.orient, opts.embedding)
            _rescue_dead([f], red, w, opts.orient, opts.embedding, [1])
            J = None if f.embedding is None else rotate_points(np.asarray(f.embedding.joints), Q.T).tolist()
            rows[str(a + base)] = dict(pen=float(f.penalty), joints=J)
    return dict(family=fam, names=list(red.full.names), rows=rows,
                diag=float(np.linalg.norm(np.ptp(m.vertices, 0))))


def moved(c, phi) -> float:
    r0, r = c["rows"]["0"], c["rows"][str(phi)]
    if r0["joints"] is None or r["joints"] is None:
        return np.inf
    idx = [c["names"].index(n) for n in ENDS[c["family"]]]
    J0, J = np.array(r0["joints"])[idx], np.array(r["joints"])[idx]
    return float(np.linalg.norm(J - J0, axis=1).max() / c["diag"])


def pair_penalty(c, phi) -> float:
    return min(c["rows"][str(phi)]["pen"], c["rows"][str(phi + 180)]["pen"])


def simulate(data: dict, yaws, margin: float) -> tuple[int, int, float]:
    like = tot = 0
    err = []
    for c in data.values():
        if not np.isfinite(pair_penalty(c, 0)):
            continue
        for th in THETAS:
            ps = [pair_penalty(c, th + a) for a in yaws]
            k = int(np.argmin(ps))
            if k and not ps[k] < (1 - margin) * ps[0]:
                k = 0
            phi = th + yaws[k]
            tot += 1
            like += moved(c, phi) < 0.05
            err.append(abs(phi))
    return like, tot, float(np.mean(err))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="cache of the landscapes (read if it exists, else written)")
    args = ap.parse_args()
    opts = default_options()
    if args.json and Path(args.json).exists():
        data = json.loads(Path(args.json).read_text())
    else:
        chars = [(c.name, c.path, c.family, c.R_up) for c in characters("dev")]
        chars += [(Path(p).stem, CORPUS / p, "human", np.eye(3)) for p in splits()["dev"]["meshes"]
                  if p.startswith("cosmic_blobs/")]
        data = {}
        for name, path, fam, R in chars:
            t0 = time.perf_counter()
            data[name] = landscape(path, fam, R, opts)
            print(f"  {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(data))
    yaws = tuple(int(a) for a in (0, *opts.orient.yaw_degrees))
    print(f"{len(data)} dev characters x {len(THETAS)} true yaws; yaws tried {yaws}")
    for m in MARGINS:
        like, tot, err = simulate(data, yaws, m)
        print(f"yaw_margin {m:4.2f}: like upright {like}/{tot} = {like / tot:.0%}, "
              f"mean residual yaw {err:.1f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
