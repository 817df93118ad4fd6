"""``--skeleton auto`` with and without pruning a later template's frames: the same choices, in less time.

With no frame and no template given, ``rigjax.rig`` orients each template in turn; a later
template's frames whose search's lower bound is not below ``rigjax.template_select.relevant_below``
(the best template so far plus the span-tie / template-gap margin and the verdict's axis gap) are
not searched. This runs the pipeline's frame-and-template choice on dev meshes both ways (the mesh
as given, and ``--random K`` seeded random frames: one of the 24 axis frames after a yaw in +-20
degrees) and prints per mesh whether everything the rig and its verdict use is identical: the
template, the frame, its penalty and embedding, the front score, the axis gap, and whether the
verdict's template-gap and axis-gap checks fire (the loser's own penalty is only known to be above
the bound when pruned, so its exact value is not compared). Dev data only (test meshes are refused).

    .venv/bin/python benchmarks/bench_template_prune.py [--meshes cosmic_blobs/Model1.obj ...] [--random 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from rigjax import pipeline
from rigjax._x64 import float64
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.orient import axis_rotations, yaw
from rigjax.params import default_options
from rigjax.skeleton import load_skeleton

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_orient_prune import CORPUS, check_dev, dev_meshes, same  # noqa: E402


def outcome(m, opts) -> tuple[tuple, float]:
    """(the compared values, seconds of the choice)."""
    templates = [load_skeleton(t, params=opts.skeleton) for t in opts.template.candidates]
    report: dict = {}
    t0 = time.perf_counter()
    try:
        skel, R, _, _, choice = pipeline._choose_frame_and_template(
            m, templates, True, None, opts, None, pipeline._Stages(False), report)
    except Exception as e:  # noqa: BLE001 (an error is an outcome too)
        return (type(e).__name__, str(e)), time.perf_counter() - t0
    o = report["orientation"]
    emb = report["templates"][0]
    v = opts.verdict
    gap = choice.get("template_gap", np.inf)
    a = (skel.name, np.round(np.eye(3) if R is None else R, 9).tobytes(), o.get("penalty"), emb["penalty"],
         choice.get("front_score"), choice.get("axis_gap", np.inf) < v.min_axis_gap,
         gap < v.min_template_gap)
    # The axis gap's value matters where the check could fire; above the bound it is some frame's.
    a += (round(choice["axis_gap"], 12) if choice.get("axis_gap", np.inf) < 2 * v.min_axis_gap else None,)
    return a, time.perf_counter() - t0


@float64
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--meshes", nargs="*", help="paths under ../shared/corpus (default: the dev meshes)")
    ap.add_argument("--random", type=int, default=0, help="random frames per mesh besides the mesh as given")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    meshes = args.meshes or dev_meshes()
    for rel in meshes:
        check_dev(rel)
    opts = default_options()
    rng = np.random.default_rng(args.seed)
    Q = axis_rotations()
    keep = pipeline.relevant_below
    print(f"{'mesh':40} {'frame':>5} {'same':>5} {'template':9} {'pruned s':>8} {'all s':>7}")
    warm = load_mesh(CORPUS / meshes[0], params=opts.normalize)
    outcome(warm, opts)  # compile once, untimed
    n_same = n = 0
    t_pruned = t_all = 0.0
    for rel in meshes:
        m0 = load_mesh(CORPUS / rel, params=opts.normalize)
        frames = [np.eye(3)] + [Q[rng.integers(24)] @ yaw(rng.uniform(-20, 20)) for _ in range(args.random)]
        for i, R in enumerate(frames):
            m = m0 if i == 0 else mesh_from_arrays(m0.input_vertices @ R.T, m0.faces, source=m0.source,
                                                   params=opts.normalize)
            runs = {}
            for mode in ("pruned", "all") if n % 2 == 0 else ("all", "pruned"):  # alternate who goes first
                if mode == "all":
                    pipeline.relevant_below = lambda *a, **k: np.inf
                try:
                    runs[mode] = outcome(m, opts)
                finally:
                    pipeline.relevant_below = keep
            (a, ta), (b, tb) = runs["pruned"], runs["all"]
            ok = same(a, b)
            n_same += ok
            n += 1
            t_pruned += ta
            t_all += tb
            print(f"{rel[-40:]:40} {i:5d} {'yes' if ok else 'NO':>5} {str(a[0]):9.9} {ta:8.2f} {tb:7.2f}",
                  flush=True)
            if not ok:
                print(f"    pruned {a}\n    all    {b}", flush=True)
    print(f"-> identical {n_same}/{n}; frame and template choice {t_pruned:.1f} s pruned, {t_all:.1f} s "
          f"searching every template fully ({t_all / max(t_pruned, 1e-9):.2f}x)")


if __name__ == "__main__":
    main()
