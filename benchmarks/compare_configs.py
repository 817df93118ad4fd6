"""Two configurations side by side, from two ``bench_real.py --json`` runs on the same split.

Per template and in all: rigs right with each, median CD-J2J of the rigged, and on the characters both
rig right the two medians and their ratio (issue 12's figure: the default against the paper's); then
every character whose "right" differs.

    python benchmarks/bench_real.py --split dev --config pinocchio2007 --json paper.json
    python benchmarks/bench_real.py --split dev --json default.json
    python benchmarks/compare_configs.py paper.json default.json [--names paper default]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys


def _median(rows: dict, models) -> float:
    xs = [rows[m]["cd_j2j"] for m in models if "cd_j2j" in rows[m]]
    return statistics.median(xs) if xs else float("nan")


def compare(a: dict, b: dict, names: tuple[str, str]) -> str:
    na, nb = names
    out = [f"{'':10s} {'n':>3s}  {'right ' + na:>14s} {'right ' + nb:>14s}  median CD-J2J {na} / {nb}"
           f"   both right: n, {na} / {nb}, ratio"]
    groups = [(t, [m for m in a if a[m].get("template") == t]) for t in ("human", "quadruped")]
    for label, ms in [*groups, ("all", list(a))]:
        both = [m for m in ms if a[m]["right"] and b[m]["right"]]
        ma, mb = _median(a, both), _median(b, both)
        out.append(f"{label:10s} {len(ms):3d}  {sum(a[m]['right'] for m in ms):14d} "
                   f"{sum(b[m]['right'] for m in ms):14d}  {_median(a, ms):6.2f} / {_median(b, ms):6.2f}"
                   f"            {len(both):3d}, {ma:5.2f} / {mb:5.2f}, x{mb / ma:.3f}")
    for m in a:
        if a[m]["right"] != b[m]["right"]:
            wa, wb = a[m].get("worst_end"), b[m].get("worst_end")
            ea = a[m].get("ends", {}).get(wa, float("nan"))
            eb = b[m].get("ends", {}).get(wb, float("nan"))
            out.append(f"  {m}: {na} {'right' if a[m]['right'] else 'wrong'} ({wa} {ea:.1f}%), "
                       f"{nb} {'right' if b[m]['right'] else 'wrong'} ({wb} {eb:.1f}%)")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("first")
    ap.add_argument("second")
    ap.add_argument("--names", nargs=2, default=["paper", "default"])
    args = ap.parse_args()
    a = {r["model"]: r for r in json.load(open(args.first))}
    b = {r["model"]: r for r in json.load(open(args.second))}
    if set(a) != set(b):
        print(f"the two runs hold different models: {sorted(set(a) ^ set(b))}", file=sys.stderr)
        return 2
    print(compare(a, b, tuple(args.names)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
