"""Learned rest pose of the template (rigjax.learn.proportions) on held-out dev folds.

For every dev artist rig of the human and quadruped templates: the discrete embedding (template's own
proportions), then the refinement with the paper's rest pose (baseline) and with rest offsets learned
without the rig's fold (humans: leave one asset family out; quadrupeds: leave one model out, as
benchmarks/bench_placement.py). On top of each, the learned placement is refitted on the same fold's
training rigs (the shipped pipeline applies it after the refinement). Prints per ridge: rigs right and
median CD-J2J (% of L), refined and placed, baseline against learned.

    python benchmarks/bench_rest.py --cache /tmp/rest_cases.pkl [--ridge 1 4] [--per-model]

Measured (2026-12-17, 28 dev rigs, trust 0.05, 2 Gauss-Newton steps; placement refitted per fold):

    ridge 1  human      right 12/16 -> 12/16  median CD-J2J refined 4.42 -> 4.51, placed 3.90 -> 4.07
    ridge 1  quadruped  right 12/12 -> 12/12  median CD-J2J refined 5.14 -> 5.03, placed 4.43 -> 4.38
    ridge 4  human      right 12/16 -> 12/16  median CD-J2J refined 4.42 -> 4.42, placed 3.90 -> 3.97
    ridge 4  quadruped  right 12/12 -> 12/12  median CD-J2J refined 5.14 -> 5.24, placed 4.43 -> 4.49

The training error falls on every fold but the pug's (humans e.g. 3.95 -> 3.86, quadrupeds 5.23 ->
4.83) and the held-out error does not: the learned rest pose does not carry across asset families, and
the placement after it already moves the joints along their bones. Not shipped ([placement]
rest_pose = false).
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import jax
import numpy as np

from rigjax.learn.placement import mapped_artist_joints
from rigjax.learn.proportions import (
    RestSettings,
    build_rest_cases,
    case_loss,
    is_right,
    learn_rest,
    linearise,
    offsets_matrix,
    refined,
)
from rigjax.placement import PlacementExample, apply_placement, fit_placement, placement_basis, side_signs

FOLDS = {"human": "family", "quadruped": "model"}


def placement_example(case, X_n):
    """The PlacementExample of a case's refined joints (normalized)."""
    skel = case.skeleton
    Xa = case.to_artist(X_n)
    depth = np.maximum(-np.asarray(case.field.value(X_n)), 0.0) / case.scale
    basis = np.asarray(placement_basis(Xa, skel.parents, depth, case.R, side_signs(skel)))
    return PlacementExample(Xa, basis, mapped_artist_joints(skel, case.gt), case.artist_joints, case.size)


def placed(case, X_n, train_pairs, tol):
    """The case's joints (artist frame) placed with a table fitted on ``train_pairs`` (case, X_n)."""
    exs = [placement_example(c, x) for c, x in train_pairs if is_right(c, c.to_artist(x), tol)]
    C, _ = fit_placement(exs, case.skeleton.symmetric, ridge=0.1, mapped_weight=0.0)
    ex = placement_example(case, X_n)
    return np.asarray(apply_placement(ex.joints, ex.basis, C))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", help="a pickle of the rest cases (built when missing)")
    ap.add_argument("--ridge", type=float, nargs="+", default=[1.0])
    ap.add_argument("--trust", type=float, default=RestSettings.trust)
    ap.add_argument("--iterations", type=int, default=RestSettings.iterations)
    ap.add_argument("--templates", nargs="+", default=["human", "quadruped"])
    ap.add_argument("--per-model", action="store_true")
    ap.add_argument("--models", nargs="+", help="dev artist models (default all)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if a.cache and Path(a.cache).exists():
        with jax.enable_x64(True):  # the fields' int64 arrays stay int64
            cases = pickle.loads(Path(a.cache).read_bytes())
    else:
        cases = build_rest_cases(a.models)
        if a.cache:
            Path(a.cache).write_bytes(pickle.dumps(cases))
    cases = [c for c in cases if c.skeleton.name in a.templates]
    print(f"{len(cases)} cases ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    theta0 = {}
    lins0 = []
    for c in cases:
        P = offsets_matrix(c.skeleton).shape[1]
        theta0[c.skeleton.name] = np.zeros(P)
        lins0.append((c, *linearise(c, np.zeros(P))))
    print(f"linearised at 0 ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    base_n = {c.model: refined(c, theta0[c.skeleton.name]) for c in cases}
    for ridge in a.ridge:
        s = RestSettings(ridge=ridge, trust=a.trust, iterations=a.iterations)
        rows = []
        for c in cases:
            key = (lambda o: o.family) if FOLDS[c.skeleton.name] == "family" else (lambda o: o.model)
            train = [o for o in cases if o.skeleton.name == c.skeleton.name and key(o) != key(c)]
            theta, rep = learn_rest(train, c.skeleton.name, s, start=(theta0[c.skeleton.name], lins0))
            X_new = refined(c, theta)
            X_base = base_n[c.model]
            train_base = [(o, base_n[o.model]) for o in train]
            train_new = [(o, refined(o, theta)) for o in train]
            pb = placed(c, X_base, train_base, s.tolerance)
            pn = placed(c, X_new, train_new, s.tolerance)
            row = dict(model=c.model, template=c.skeleton.name,
                       refined_base=case_loss(c, c.to_artist(X_base)),
                       refined_new=case_loss(c, c.to_artist(X_new)),
                       placed_base=case_loss(c, pb), placed_new=case_loss(c, pn),
                       right_base=is_right(c, pb, s.tolerance), right_new=is_right(c, pn, s.tolerance),
                       theta_max=float(np.abs(theta).max()), train_loss=rep["loss"])
            rows.append(row)
            if a.per_model:
                print(f"  {c.model:34s} refined {row['refined_base']:5.2f} -> {row['refined_new']:5.2f}"
                      f"  placed {row['placed_base']:5.2f} -> {row['placed_new']:5.2f}"
                      f"  right {row['right_base']:d}->{row['right_new']:d}  |theta| {row['theta_max']:.3f}"
                      f"  train {np.round(rep['loss'], 3)}", file=sys.stderr, flush=True)
        for t in a.templates:
            r = [x for x in rows if x["template"] == t]
            if not r:
                continue
            med = {k: float(np.median([x[k] for x in r]))
                   for k in ("refined_base", "refined_new", "placed_base", "placed_new")}
            right = f"{sum(x['right_base'] for x in r)}/{len(r)} -> {sum(x['right_new'] for x in r)}/{len(r)}"
            print(f"ridge {ridge:g} trust {a.trust:g} {t:10s} right {right}  median CD-J2J refined "
                  f"{med['refined_base']:.2f} -> {med['refined_new']:.2f}, placed {med['placed_base']:.2f}"
                  f" -> {med['placed_new']:.2f}", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
