"""Learned joint placement (issue 12 item 4): choose its settings on held-out dev folds.

Every dev artist rig is rigged once with the placement off (``--cache DIR`` keeps them: one JSON per
model). For each ``--ridge`` x ``--mapped-weight``, every rig is placed by a table learned without its
fold (:func:`rigjax.learn.placement.validate`): humans leave one asset family out; quadrupeds leave
one model out (11 of the 12 dev quadrupeds are one family, so leaving it out would learn from the fox
alone). Printed per template: rigs right without / with the placement, median CD-J2J (all, and on
the rigs right both ways), mean distance of the mapped joints to the artist's (% of L).

The settings chosen are those with the lowest sum of the two templates' held-out median CD-J2J among
those that keep every template's right count; ``--write`` then learns on all right dev rigs with
them and writes ``configs/placement/<template>.toml`` (what ``rigjax learn placement --config
configs/learn/placement.toml --out configs/placement`` reproduces).

    python benchmarks/bench_placement.py --cache /tmp/placement [--ridge 0.03 0.1 0.3]
        [--mapped-weight 0 0.5] [--per-model] [--write] [--jobs 2]

The placement is applied here without the pipeline's keep-inside step (no distance field at hand);
``bench_real.py --split dev`` measures the whole pipeline with it.
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

from rigjax._cache import enable_compilation_cache
from rigjax._config import packaged
from rigjax.evaluate import shared_root
from rigjax.learn.placement import PlacementSettings, build_cases, validate, write_tables

FOLDS = {"human": "family", "quadruped": "model"}


def _median(xs):
    return statistics.median(xs) if xs else float("nan")


def summary(rows: list[dict]) -> dict[str, dict]:
    out = {}
    for t in sorted({r["template"] for r in rows}):
        rs = [r for r in rows if r["template"] == t]
        both = [r for r in rs if r["before"]["right"] and r["after"]["right"]]
        out[t] = dict(
            n=len(rs), right_before=sum(r["before"]["right"] for r in rs),
            right_after=sum(r["after"]["right"] for r in rs),
            cd_before=_median([r["before"]["cd"] for r in rs]),
            cd_after=_median([r["after"]["cd"] for r in rs]),
            cd_both_before=_median([r["before"]["cd"] for r in both]),
            cd_both_after=_median([r["after"]["cd"] for r in both]),
            mapped_before=float(np.mean([r["before"]["mapped"] for r in rs])),
            mapped_after=float(np.mean([r["after"]["mapped"] for r in rs])),
        )
    return out


def print_summary(s: dict[str, dict], settings: PlacementSettings) -> None:
    print(f"ridge {settings.ridge:g}, mapped_weight {settings.mapped_weight:g}:")
    for t, v in s.items():
        print(f"  {t:10s} ({FOLDS.get(t, 'family')} folds) n={v['n']:2d}  right {v['right_before']:2d} -> "
              f"{v['right_after']:2d}  median CD-J2J {v['cd_before']:5.2f} -> {v['cd_after']:5.2f} "
              f"(x{v['cd_after'] / v['cd_before']:.2f}; both right {v['cd_both_before']:5.2f} -> "
              f"{v['cd_both_after']:5.2f})  mapped {v['mapped_before']:5.2f} -> {v['mapped_after']:5.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", required=True, help="folder for the unplaced rigs (one JSON per model)")
    ap.add_argument("--ridge", type=float, nargs="+", default=[0.03, 0.1, 0.3])
    ap.add_argument("--mapped-weight", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--jobs", type=int, default=1, help="worker processes rigging the models")
    ap.add_argument("--per-model", action="store_true", help="print every held-out model (chosen settings)")
    ap.add_argument("--write", action="store_true", help="write configs/placement/<template>.toml")
    args = ap.parse_args()
    try:
        shared_root(dev_fallback=True)
    except Exception as e:  # noqa: BLE001 - any reason the data is missing: say it, exit 2
        print(f"needs ../shared (the rigged corpora): {e}", file=sys.stderr)
        return 2
    enable_compilation_cache()
    cases = build_cases(cache=args.cache, jobs=args.jobs)
    counts = {}
    for c in cases:
        n, r = counts.get(c.skeleton.name, (0, 0))
        counts[c.skeleton.name] = (n + 1, r + c.right)
    text = ", ".join(f"{t} {n} ({r} right)" for t, (n, r) in counts.items())
    print(f"{len(cases)} dev artist rigs: {text}")
    results = []
    for ridge in args.ridge:
        for mw in args.mapped_weight:
            settings = PlacementSettings(ridge=ridge, mapped_weight=mw)
            rows = validate(cases, settings, FOLDS)
            s = summary(rows)
            print_summary(s, settings)
            keeps = all(v["right_after"] >= v["right_before"] for v in s.values())
            results.append((not keeps, sum(v["cd_after"] for v in s.values()), settings, rows))
    results.sort(key=lambda r: (r[0], r[1]))
    _, _, best, rows = results[0]
    print(f"chosen: ridge {best.ridge:g}, mapped_weight {best.mapped_weight:g}")
    if args.per_model:
        for r in rows:
            b, a = r["before"], r["after"]
            print(f"    {r['model']:34s} {r['family']:14s} n={r['n_train']:2d}  right {b['right']:d}->"
                  f"{a['right']:d}  CD {b['cd']:5.2f}->{a['cd']:5.2f}  mapped {b['mapped']:5.2f}->"
                  f"{a['mapped']:5.2f}")
    if args.write:
        out = packaged("placement")
        for p in write_tables(cases, out, best, note="Chosen on dev folds by benchmarks/bench_placement.py."):
            print(f"wrote {p}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
