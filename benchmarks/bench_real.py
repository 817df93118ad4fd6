"""Real game characters (issue 11): rig each humanoid / quadruped with its template, upright as its
correspondence says, and say per model whether it rigged, whether it is right, its CD metrics and
the rig's verdict.

Models, dev: every ``configs/correspondence/*.toml`` whose ground truth lies in ``rigged_more/`` or is
a dev model of ``rigged/`` (``configs/splits.toml``). Test (the held-out figure only, never for tuning):
the humanoids and quadrupeds of ``rigged_test/`` (class and facing / up from its ``SOURCES.md``) and the
``modelsresource/`` cases with a template and a ``gt_skeleton`` (named ``modelsresource/<id>``); they
have no hand-written correspondence, so the joint map comes from
:func:`rigjax.correspondence.auto_correspondence`; ``--with-rigged-test`` adds the test models of
``rigged/`` (hand-written maps). ModelsResource cases have no skin weights: every artist joint is
compared and the "right" check uses the mapped joint and its subtree's bones only.

Right: the predicted head, hands and feet (humans: ``head, lhand, rhand, lfoot, rfoot``, a foot the
rig has no toe joint for falls back to the ankle; quadrupeds: ``head`` and the four feet) each lie
within ``--tol`` (default 10%) of the character's size (``L``, the longest bounding-box side) of
the artist's mapped joint, of a bone of its subtree (fingers, toes, head top), or of the segment
from that joint to the centroid of the skin its subtree carries (dominant weight): the template's
hand and foot are leaves placed at the extremity and its head a fat joint near the head's centre,
where the artist's joints sit at the wrist, ankle and skull base.

    python benchmarks/bench_real.py [--split dev|test] [--models NAME ...] [--tol 0.10] [--json out.json]
        [--config user.toml] [--with-rigged-test] [--check-maps]

``--check-maps`` only loads the split's ground truths and prints, per model, how many of the "right"
check's end joints the correspondence maps (nothing is rigged).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import rigjax
from rigjax._cache import enable_compilation_cache
from rigjax.errors import RigError
from rigjax.evaluate import END_JOINTS, end_errors, evaluate_rig, split_ground_truth
from rigjax.evaluate import split_models as evaluate_split_models

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"


def split_models(split: str, with_rigged_test: bool = False) -> list[str]:
    """Models of the split with a template (:func:`rigjax.evaluate.split_models`). dev: every
    correspondence config of ``rigged_more/`` and of the dev models of ``rigged/``. test: the
    humanoids / quadrupeds of ``rigged_test/`` and ``modelsresource/<id>`` for the cases with a
    template and a ground-truth skeleton (plus, with ``with_rigged_test``, the hand-mapped test
    models of ``rigged/``)."""
    return evaluate_split_models(split, SHARED, rigged=split == "dev" or with_rigged_test, templated=True)


def ground_truth(model: str):
    """The ground truth of a split model (hand-written map, or automatic for the test corpora)."""
    return split_ground_truth(model, SHARED)


def verdict_text(report: dict) -> str:
    v = report.get("verdict")
    if v is None:
        return "-"
    if isinstance(v, dict):
        for k in ("level", "verdict", "status", "label"):
            if k in v:
                return str(v[k])
        return json.dumps(v)[:40]
    return str(v)


def rig_one(model: str, tol: float, config) -> dict:
    row: dict = {"model": model}
    t0 = time.perf_counter()
    try:
        gt = ground_truth(model)
        row["template"] = gt.template
        # Upright as the correspondence says: its rotation, or the frame as given (no automatic search).
        R = np.eye(3) if gt.input_rotation is None else gt.input_rotation
        r = rigjax.rig(gt.mesh_path, gt.template, config=config, rotate=R)
        weights = np.asarray(r.weights, dtype=np.float64)
        idx = np.asarray(r.mesh.input_to_mesh, dtype=np.int64)
        pw = np.where(idx[:, None] >= 0, weights[np.maximum(idx, 0)], 0.0)
        ev = evaluate_rig(r.joints, r.parents, r.names, pw, gt)
        ends = end_errors(np.asarray(r.joints), r.names, gt, gt.template)
        row.update(
            status="rigged", cd_j2j=ev["cd_j2j"], cd_j2b=ev["cd_j2b"], cd_b2b=ev["cd_b2b"], ends=ends,
            worst_end=max(ends, key=ends.get) if ends else None,
            right=bool(ends) and max(ends.values()) <= 100.0 * tol, verdict=verdict_text(r.report),
            components=(r.report.get("counts") or {}).get("graph_components"),
            joints=np.asarray(r.joints).tolist(), names=list(r.names),
        )
    except RigError as e:
        row.update(status="error", error=f"{type(e).__name__}: {str(e).splitlines()[0]}", right=False)
    row["seconds"] = time.perf_counter() - t0
    return row


def _f(x, spec="6.2f"):
    return "-".rjust(int(spec.rstrip("df").split(".")[0])) if x is None else format(x, spec)


def table(rows: list[dict], tol: float) -> str:
    head = f"{'model':<32s} {'tmpl':<5s} {'comp':>4s} {'right':<5s} {'CD-J2J':>6s} {'J2B':>6s} {'B2B':>6s} " \
           f"{'worst end':<16s} {'verdict':<10s} {'s':>5s}  status"
    lines = [head, "-" * len(head)]
    for r in rows:
        worst = "-"
        if r.get("worst_end"):
            worst = f"{r['worst_end']} {r['ends'][r['worst_end']]:.1f}%"
        lines.append(
            f"{r['model']:<32s} {str(r.get('template', '-'))[:5]:<5s} {_f(r.get('components'), '4d')} "
            f"{('yes' if r['right'] else 'no'):<5s} {_f(r.get('cd_j2j'))} {_f(r.get('cd_j2b'))} "
            f"{_f(r.get('cd_b2b'))} {worst:<16s} {str(r.get('verdict', '-')):<10s} {r['seconds']:5.0f}  "
            f"{r['status'] if r['status'] != 'error' else r['error']}"
        )
    lines.append("-" * len(head))
    for t in ("human", "quadruped", None):
        sel = [r for r in rows if t is None or r.get("template") == t]
        ok = [r for r in sel if r["status"] == "rigged"]
        med = statistics.median([r["cd_j2j"] for r in ok]) if ok else float("nan")
        lines.append(
            f"{t or 'all':<10s}: {len(sel)} models, {len(ok)} rigged, {sum(r['right'] for r in sel)} right "
            f"(ends within {100 * tol:.0f}% of L), median CD-J2J of the rigged {med:.2f}"
        )
    return "\n".join(lines)


def end_joints(gt) -> tuple[int, int]:
    """(mapped, checked): how many of the "right" check's end joints the correspondence maps."""
    n = sum(any(gt.correspondence.get(c) for c in (spec if isinstance(spec, tuple) else (spec,)))
            for spec in END_JOINTS[gt.template])
    return n, len(END_JOINTS[gt.template])


def check_maps(models: list[str]) -> int:
    """Load every model's ground truth; print only counts (models, mapped end joints), no names."""
    got = {m: ground_truth(m) for m in models}
    bad = 0
    for t in END_JOINTS:
        sel = {m: end_joints(g) for m, g in got.items() if g.template == t}
        full = sum(a == b for a, b in sel.values())
        bad += len(sel) - full
        print(f"{t:<10s}: {len(sel)} ground truths loaded, {full} with every end joint mapped, "
              f"{sum(a for a, _ in sel.values())}/{sum(b for _, b in sel.values())} end joints mapped")
        for m, (a, b) in sel.items():
            if a < b:
                print(f"    {m}: {a}/{b} end joints mapped")
    other = [m for m, g in got.items() if g.template not in END_JOINTS]
    if other:
        print(f"{len(other)} models without a template: {' '.join(other)}")
    return 1 if bad or other else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", choices=("dev", "test"), default="dev",
                    help="dev (default) for development; test only for the final figure")
    ap.add_argument("--models", nargs="*", help="only these models (must belong to the split)")
    ap.add_argument("--tol", type=float, default=0.10, help="'right' tolerance, fraction of L (default 0.10)")
    ap.add_argument("--config", help="user TOML passed to rigjax.rig")
    ap.add_argument("--json", help="write the rows to this JSON file")
    ap.add_argument("--with-rigged-test", action="store_true",
                    help="test split: also the hand-mapped test models of rigged/")
    ap.add_argument("--check-maps", action="store_true",
                    help="only load the ground truths and count the mapped end joints (rigs nothing)")
    args = ap.parse_args()
    if not (SHARED / "corpus").is_dir():
        print("needs ../shared/corpus (the rigged corpora)", file=sys.stderr)
        return 2
    models = split_models(args.split, args.with_rigged_test)
    if args.models:
        bad = sorted(set(args.models) - set(models))
        if bad:
            print(f"not models of the {args.split} split: {' '.join(bad)}", file=sys.stderr)
            return 2
        models = [m for m in models if m in args.models]
    if args.check_maps:
        return check_maps(models)
    enable_compilation_cache()
    rows = []
    for m in models:
        rows.append(rig_one(m, args.tol, args.config))
        r = rows[-1]
        print(f"  {m}: {r['status']} {'right' if r['right'] else 'wrong'} ({r['seconds']:.0f} s)",
              file=sys.stderr, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float) + "\n")
    print(table(rows, args.tol))
    return 0


if __name__ == "__main__":
    sys.exit(main())
