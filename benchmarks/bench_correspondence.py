"""How well the automatic correspondence (rigjax.correspondence.auto_correspondence) reproduces the
hand-written dev maps (``configs/correspondence/*.toml``, dev models only: the test models of
``rigged/`` in ``configs/splits.toml`` are left out).

Per model and in total: the template joints whose automatic artist joint equals the hand-written one
(an unmapped joint agrees when both are unmapped), and the same on the joints bench_real's "right"
check uses (human: head, hands, feet else ankles; quadruped: head and the four feet).

    python benchmarks/bench_correspondence.py [--verbose]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from rigjax._config import packaged, read_toml, splits
from rigjax.correspondence import auto_correspondence

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"

#: The joints of bench_real's "right" check (a tuple: the first one the hand-written map has).
ENDS = {
    "human": ["head", "lhand", "rhand", ("lfoot", "lankle"), ("rfoot", "rankle")],
    "quadruped": ["head", "lffoot", "rffoot", "lhfoot", "rhfoot"],
}


def dev_configs() -> list[Path]:
    """The correspondence configs of dev models with a template."""
    test = set(splits()["test"].get("rigged", []))
    out = []
    for path in sorted(packaged("correspondence").glob("*.toml")):
        cfg = read_toml(path)
        if cfg.get("template") and path.stem not in test and cfg.get("corpus", "rigged") != "rigged_test":
            out.append(path)
    return out


def artist_skeleton(cfg: dict, shared: Path):
    """(names, parents, bind positions) of the config's ``gt_skeleton`` file."""
    js = json.loads((shared / "corpus" / cfg.get("corpus", "rigged") / cfg["gt_skeleton"]).read_text())
    joints = js["skins"][0]["joints"]
    names = [j["name"] for j in joints]
    parents = [names.index(j["parent"]) if j.get("parent") else -1 for j in joints]
    return names, np.array(parents), np.array([j["bind_world"] for j in joints], dtype=np.float64)


def compare(cfg: dict, shared: Path) -> dict:
    """{model, template, agree, total, end_agree, end_total, diffs: [(joint, hand, auto)]}."""
    names, parents, P = artist_skeleton(cfg, shared)
    tmpl = cfg["template"]
    auto = auto_correspondence(names, parents, P, tmpl, up=cfg.get("up", "+y"),
                               facing=cfg.get("facing", "+z"))
    hand = {k: (v or None) for k, v in cfg.get("joints", {}).items()}
    keys = list(auto)
    diffs = [(k, hand.get(k), auto[k]) for k in keys if hand.get(k) != auto[k]]
    ends = []
    for spec in ENDS[tmpl]:
        cands = spec if isinstance(spec, tuple) else (spec,)
        ends.append(next((c for c in cands if hand.get(c)), cands[-1]))
    end_ok = sum(hand.get(k) == auto.get(k) for k in ends)
    return dict(model=cfg.get("model"), template=tmpl, agree=len(keys) - len(diffs), total=len(keys),
                end_agree=end_ok, end_total=len(ends), diffs=diffs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--verbose", action="store_true", help="print every disagreeing joint")
    args = ap.parse_args()
    if not (SHARED / "corpus").is_dir():
        print("needs ../shared/corpus (the rigged corpora)", file=sys.stderr)
        return 2
    rows = [compare(read_toml(p), SHARED) for p in dev_configs()]
    print(f"{'model':<34s} {'tmpl':<9s} {'all':>7s} {'ends':>5s}")
    for r in rows:
        print(f"{r['model']:<34s} {r['template']:<9s} {r['agree']:>3d}/{r['total']:<3d} "
              f"{r['end_agree']:>2d}/{r['end_total']}")
        if args.verbose:
            for k, h, a in r["diffs"]:
                print(f"    {k:<10s} hand {h!s:<24s} auto {a}")
    for t in ("human", "quadruped", None):
        sel = [r for r in rows if t is None or r["template"] == t]
        a, n = sum(r["agree"] for r in sel), sum(r["total"] for r in sel)
        ea, en = sum(r["end_agree"] for r in sel), sum(r["end_total"] for r in sel)
        print(f"{t or 'all':<10s}: {len(sel)} models, joints {a}/{n} ({100 * a / max(n, 1):.1f}%), "
              f"end joints {ea}/{en} ({100 * ea / max(en, 1):.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
