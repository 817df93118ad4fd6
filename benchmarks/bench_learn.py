"""Relearned penalty weights on dev: uniform vs the paper's vs learned (rigjax/learn.py).

Discrete weights: for every dev example (the original's embeddings of the 10 dev reference meshes,
procedural characters, rigged dev models through their correspondence), the share embedded
correctly (every reduced joint within ``tau`` of its good sphere) and the mean reduced-joint
distance to the good spheres (normalized units, the mesh's longest side 0.9), per source.
Refinement weights: RMSE and mean joint distance to the ground truth after refinement, paper vs
learned. Dev data only; the test split is for ``rigjax eval --split test --config FILE``.

    .venv/bin/python benchmarks/bench_learn.py [--discrete FILE] [--refine FILE]
        [--skip-refine] [--skip-discrete] [--out DIR]

Without ``--discrete`` / ``--refine`` the weights are learned first with ``configs/learn/*.toml``
(``--out DIR`` keeps the TOMLs). Needs ../shared for the reference and rigged examples (skipped
with a note otherwise).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from rigjax import learn
from rigjax._config import packaged, splits
from rigjax.params import default_options, load_options

PAPER = default_options().weights

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
RIGGED = ["cesium_man", "fox", "quaternius_wolf", "male_base_mesh"]


def _args():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--discrete", help="learned weights TOML (default: learn now)")
    ap.add_argument("--refine", help="learned weights TOML (default: learn now)")
    ap.add_argument("--skip-discrete", action="store_true")
    ap.add_argument("--skip-refine", action="store_true")
    ap.add_argument("--out", help="folder for the learned TOMLs")
    return ap.parse_args()


def _table(label: str, groups: dict[str, list], weights: dict[str, np.ndarray], tau: float):
    print(f"\n{label}: share embedded correctly (tau {tau}) / mean reduced-joint distance / failures")
    head = f"{'source':22s} {'n':>3s}" + "".join(f" {k:>24s}" for k in weights)
    print(head)
    total = {k: [] for k in weights}
    for src, exs in groups.items():
        if not exs:
            continue
        cells = []
        for k, w in weights.items():
            e = learn.evaluate_discrete(exs, w, tau)
            total[k] += e["rows"]
            cells.append(f"{e['correct']:7.1%} {e['mean_dist']:7.4f} {e['failed']:3d}")
        print(f"{src:22s} {len(exs):3d}" + "".join(f" {c:>24s}" for c in cells))
    cells = []
    for k in weights:
        s = learn.summarize(total[k])
        cells.append(f"{s['correct']:7.1%} {s['mean_dist']:7.4f} {s['failed']:3d}")
    print(f"{'all dev':22s} {len(total[next(iter(weights))]):3d}" + "".join(f" {c:>24s}" for c in cells))


def discrete(args, have_shared: bool):
    cfg = learn.load_config(packaged("learn", "discrete.toml"))
    paper = np.asarray(PAPER.discrete)
    uniform = np.full(9, float(cfg["learn"].get("uniform", np.mean(paper))))
    data = dict(cfg["data"])
    if not have_shared:
        data["sources"] = [s for s in data["sources"] if s == "procedural"]
        print("note: ../shared absent: procedural examples only")
    t0 = time.perf_counter()
    if args.discrete:
        w = np.asarray(load_options(args.discrete).weights.discrete)
        print(f"learned discrete weights from {args.discrete}")
        train = learn.build_examples(data, shared=SHARED)
    else:
        train = learn.build_examples(data, shared=SHARED)
        w0 = learn.initial_weights(cfg, "discrete")
        res = learn.learn_discrete(train, learn.discrete_settings(cfg), weights0=w0)
        w = res.weights
        n, sel = len(res.examples), res.extra["selected"]
        print(f"learned in {res.seconds:.1f} s on {n} dev examples (iteration {sel} selected)")
        print(learn.format_curve(res))
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            text = learn.weights_toml(w, np.asarray(PAPER.refine), "bench_learn.py: learned discrete")
            (Path(args.out) / "learned_discrete.toml").write_text(text)
    print("weights   " + " ".join(f"{n:>10s}" for n in learn.DISCRETE_NAMES))
    for k, v in (("uniform", uniform), ("paper", paper), ("learned", w)):
        print(f"{k:9s} " + " ".join(f"{x:10.4f}" for x in v))
    hold = learn.build_examples({**data, **cfg["eval"]["data"]}, shared=SHARED)
    groups = {
        "reference (train)": [e for e in train if e.source == "reference"],
        "procedural (train)": [e for e in train if e.source == "procedural"],
        "procedural (held out)": hold,
    }
    if have_shared:
        rigged = [r for r in RIGGED if r in splits()["dev"]["rigged"]]
        rigged_data = {"sources": ["rigged"], "rigged": rigged}
        groups["rigged dev (unused)"] = learn.build_examples(rigged_data, shared=SHARED)
    _table("discrete", groups, {"uniform": uniform, "paper": paper, "learned": w}, cfg["learn"]["tau"])
    print(f"discrete benchmark: {time.perf_counter() - t0:.1f} s")


def refine(args, have_shared: bool):
    cfg = learn.load_config(packaged("learn", "refine.toml"))
    data = dict(cfg["data"])
    if not have_shared:
        data["sources"] = [s for s in data["sources"] if s == "procedural"]
    t0 = time.perf_counter()
    train = learn.build_examples(data, shared=SHARED)
    paper = np.asarray(PAPER.refine)
    if args.refine:
        w = np.asarray(load_options(args.refine).weights.refine)
    else:
        res = learn.learn_refine(
            train, learn.refine_settings(cfg), weights0=learn.initial_weights(cfg, "refine"),
            refine=learn.refine_params(cfg),
        )
        w = res.weights
        print(f"\nlearned refinement weights in {res.seconds:.1f} s on {len(res.examples)} dev examples")
        print(learn.format_curve(res))
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            text = learn.weights_toml(np.asarray(PAPER.discrete), w, "bench_learn.py: learned refine")
            (Path(args.out) / "learned_refine.toml").write_text(text)
    print("weights  " + " ".join(f"{n:>12s}" for n in learn.REFINE_NAMES))
    for k, v in (("paper", paper), ("learned", w)):
        print(f"{k:8s} " + " ".join(f"{x:12.5g}" for x in v))
    hold = learn.build_examples({**data, **cfg["eval"]["data"]}, shared=SHARED)
    groups = {
        "procedural (train)": [e for e in train if e.source == "procedural"],
        "rigged (train)": [e for e in train if e.source == "rigged"],
        "procedural (held out)": hold,
    }
    print("\nrefinement: RMSE / mean joint distance to the ground truth (normalized units); start = discrete")
    print(f"{'source':22s} {'n':>3s} {'start':>8s} {'paper':>17s} {'learned':>17s}")
    for src, exs in groups.items():
        if not exs:
            continue
        p = learn.evaluate_refine(exs, paper, learn.refine_params(cfg))
        q = learn.evaluate_refine(exs, w, learn.refine_params(cfg))
        print(
            f"{src:22s} {len(exs):3d} {p['start_error']:8.4f} {p['rmse']:8.4f} {p['mean_error']:8.4f} "
            f"{q['rmse']:8.4f} {q['mean_error']:8.4f}"
        )
    print(f"refine benchmark: {time.perf_counter() - t0:.1f} s")


def main():
    args = _args()
    have_shared = (SHARED / "reference" / "pinocchio").is_dir()
    if not args.skip_discrete:
        discrete(args, have_shared)
    if not args.skip_refine:
        refine(args, have_shared)


if __name__ == "__main__":
    main()
