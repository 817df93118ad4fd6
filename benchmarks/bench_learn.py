"""Relearned penalty weights on dev: uniform vs the paper's vs learned (rigjax/learn.py).

Discrete weights: for every dev example (the original's embeddings of the 10 dev reference meshes,
procedural characters, rigged dev models through their correspondence), the share embedded
correctly (every reduced joint within ``tau`` of its good sphere) and the mean reduced-joint
distance to the good spheres (normalized units, the mesh's longest side 0.9), per source.
Refinement weights: RMSE and mean joint distance to the ground truth after refinement, paper vs
learned. Dev data only; the test split is for ``rigjax eval --split test --config FILE``.

    .venv/bin/python benchmarks/bench_learn.py [--discrete FILE] [--refine FILE]
        [--skip-refine] [--skip-discrete] [--out DIR]
    .venv/bin/python benchmarks/bench_learn.py --folds grouped|family [--config FILE] [--json OUT]
        [--cache DIR] [--models NAME ...]

``--folds``: leave-one-family-out validation of the discrete weights learned from the dev artist
rigs (``configs/learn/artist.toml``: every dev model of ``rigged/`` and ``rigged_more/`` with a
template). ``family``: one fold per asset family (:func:`rigjax.learn.data.family`: ``quaternius``,
``kaykit``, ``gdquest``, ``godot``, and each other ``rigged/`` model on its own); ``grouped``: three
folds, ``quaternius`` / the other game sources (``kaykit``, ``gdquest``, ``godot``) / the ``rigged/``
models of other sources (``cesium_man``, ``male_base_mesh``, ``fox``). A fold learns from uniform on
the other folds' models and is validated on its own, with the pipeline's search (exact): "right" =
the predicted discrete embedding's head, hands and feet within 10% of L of the artist's (the test of
``benchmarks/bench_real.py``, before refinement), site error = mean distance of the predicted
reduced joints to their labels (% of L). Paper weights vs learned, per fold and pooled.

Without ``--discrete`` / ``--refine`` the weights are learned first with ``configs/learn/*.toml``
(``--out DIR`` keeps the TOMLs). Needs ../shared for the reference and rigged examples (skipped
with a note otherwise).
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import time
from pathlib import Path

import numpy as np

from rigjax import learn
from rigjax._config import packaged, splits
from rigjax.errors import EmbeddingError
from rigjax.evaluate import end_errors
from rigjax.learn.data import dev_rigged_models, family
from rigjax.params import default_options, load_options
from rigjax.search import discrete_embed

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
    ap.add_argument("--folds", choices=["family", "grouped"], help="leave-one-family-out folds (artist rigs)")
    ap.add_argument("--config", default=str(packaged("learn", "artist.toml")),
                    help="learning config (--folds)")  # fmt: skip
    ap.add_argument("--tol", type=float, default=0.10, help="'right': ends within tol * L (default 0.10)")
    ap.add_argument("--models", nargs="*", help="restrict --folds to these dev models")
    ap.add_argument("--json", help="write the --folds rows here")
    ap.add_argument("--cache", help="folder of pickled artist-rig examples (--folds; made when absent)")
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


#: The grouped folds (each a union of whole families).
GROUPS = {"quaternius": ("quaternius",), "other games": ("kaykit", "gdquest", "godot"),
          "rigged/ others": ("cesium_man", "male_base_mesh", "fox")}  # fmt: skip


def fold_of(name: str, how: str) -> str:
    f = family(name)
    if how == "family":
        return f
    return next((g for g, fams in GROUPS.items() if f in fams), f)


def judge(ex, weights, tol: float) -> dict:
    """One artist rig embedded with ``weights`` by the pipeline's search: right, site error (% of L)."""
    row = dict(name=ex.name, family=family(ex.name))
    try:
        emb = discrete_embed(ex.graph, ex.reduced, np.asarray(weights, float))
    except EmbeddingError as e:
        return dict(row, failed=True, right=False, site_error=float("nan"), error=str(e).splitlines()[0])
    L = 0.9  # the normalized mesh's longest side
    nearest = ex.info.get("nearest", ex.good)  # the nearest-sphere label, whatever the learner was taught
    site = 100.0 * float(learn.site_distances(ex.graph, nearest, emb.sites).mean()) / L
    gt, mesh, R = ex.info["gt"], ex.info["mesh"], ex.info["rotation"]
    joints = mesh.to_input(np.asarray(emb.joints))
    joints = joints if R is None else joints @ np.asarray(R)  # back to the mesh's own frame
    ends = end_errors(joints, list(ex.skeleton.names), gt, gt.template)
    right = bool(ends) and max(ends.values()) <= 100.0 * tol
    return dict(row, failed=False, right=right, site_error=site, ends=ends)


def _cell(rows: list[dict]) -> str:
    ok = [r["site_error"] for r in rows if not r["failed"]]
    med = statistics.median(ok) if ok else float("nan")
    return f"{sum(r['right'] for r in rows):3d}/{len(rows):<3d} {med:6.2f}"


def _cached_examples(names: list[str], label: str, cache: str | None) -> list:
    """The artist-rig examples, pickled per model under ``cache`` (delete it when the discretization
    or the labels change: it is keyed by name and label only)."""
    out = []
    for name in names:
        path = Path(cache) / f"{name}.{label}.pkl" if cache else None
        if path is not None and path.exists():
            out.append(pickle.loads(path.read_bytes()))
            continue
        ex = learn.rigged_example(name, SHARED, label)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(pickle.dumps(ex))
        out.append(ex)
    return out


def folds(args):
    t0 = time.perf_counter()
    cfg = learn.load_config(args.config)
    settings = learn.discrete_settings(cfg)
    names = args.models or dev_rigged_models()
    label = cfg["data"].get("rigged_label", "nearest")
    examples = _cached_examples(names, label, args.cache)
    t_data = time.perf_counter() - t0
    paper = np.asarray(PAPER.discrete)
    fold_names = sorted({fold_of(e.name, args.folds) for e in examples})
    rows, learned = {"paper": [], "learned": []}, {}
    print(f"{len(examples)} dev artist rigs, {len(fold_names)} folds ({args.folds}), "
          f"examples in {t_data:.0f} s")
    for fold in fold_names:
        t1 = time.perf_counter()
        val = [e for e in examples if fold_of(e.name, args.folds) == fold]
        train = [e for e in examples if fold_of(e.name, args.folds) != fold]
        assert not {family(e.name) for e in val} & {family(e.name) for e in train}
        res = learn.learn_discrete(train, settings, weights0=learn.initial_weights(cfg, "discrete"))
        learned[fold] = res.weights
        for label, w in (("paper", paper), ("learned", res.weights)):
            for ex in val:
                rows[label].append(dict(judge(ex, w, args.tol), fold=fold))
        sel = res.extra["selected"]
        print(f"fold {fold!r}: train {len(res.examples)} (excluded {len(res.excluded)}), "
              f"validate {len(val)}; "
              f"iteration {sel} selected ({res.curve[sel]['n_correct']}/{len(res.examples)} train right by "
              f"tau); learned in {res.seconds:.0f} s, fold {time.perf_counter() - t1:.0f} s", flush=True)
        for k, v in res.excluded.items():
            print(f"  excluded {k}: {v}")
    print(f"\nright = ends within {100 * args.tol:.0f}% of L (discrete embedding, exact search); "
          "site = median over models of the mean reduced-joint distance to the label (% of L)")
    print(f"{'fold':18s} {'n':>3s}   {'paper right  site':>18s}   {'learned right  site':>20s}")
    for fold in fold_names + ["all (pooled)"]:
        sel = {k: [r for r in v if fold == "all (pooled)" or r["fold"] == fold] for k, v in rows.items()}
        n = len(sel["paper"])
        print(f"{fold:18s} {n:3d}   {_cell(sel['paper']):>18s}   {_cell(sel['learned']):>20s}")
    print("\nper model (paper -> learned): right, site error % of L")
    for p, q in zip(rows["paper"], rows["learned"]):
        a, b = ("yes" if r["right"] else "no" for r in (p, q))
        print(f"  {p['name']:32s} {p['fold']:16s} {a:3s} {p['site_error']:6.2f} -> "
              f"{b:3s} {q['site_error']:6.2f}")
    print("\nlearned weights per fold  " + " ".join(f"{n:>8s}" for n in learn.DISCRETE_NAMES))
    print(f"{'paper':25s} " + " ".join(f"{x:8.4f}" for x in paper))
    for fold, w in learned.items():
        print(f"{fold:25s} " + " ".join(f"{x:8.4f}" for x in w))
    print(f"folds benchmark: {time.perf_counter() - t0:.0f} s")
    if args.json:
        out = dict(rows=rows, learned={k: v.tolist() for k, v in learned.items()}, folds=args.folds,
                   config=args.config, seconds=time.perf_counter() - t0)  # fmt: skip
        Path(args.json).write_text(json.dumps(out, indent=1))


def main():
    args = _args()
    if args.folds:
        folds(args)
        return
    have_shared = (SHARED / "reference" / "pinocchio").is_dir()
    if not args.skip_discrete:
        discrete(args, have_shared)
    if not args.skip_refine:
        refine(args, have_shared)


if __name__ == "__main__":
    main()
