"""Trust benchmark: orientation search, template choice and the rig verdict on a split.

For every humanoid / four-legged mesh of the split whose orientation is known (Pinocchio demo and
Cosmic Blobs meshes stand y-up facing +z; the rigged corpora give up/facing in their SOURCES.md or
correspondence configs):

1. orientation: the mesh is turned by a random frame (one of the 24 axis frames times a yaw in
   +-20 degrees, seeded) and rigjax.orient.orient must find it back (error < 30 degrees);
2. template: rigjax.template_select ranks human / quadruped / horse (family counted);
3. verdict: right rigs (the correct template in the true frame, when the rig passes the
   plausibility check below and is not a known-wrong rig) and wrong rigs made on purpose (the
   180-degree yaw frame, the best frame with other axes, the other template, a hand / the tail
   forced elsewhere by a hint): catch rate and false-alarm rate of rigjax.verdict.

Discretizations are cached in --cache (default /tmp/rigjax-trust-cache). Only the dev split may
be used to tune anything; --split test only reports.

    python benchmarks/bench_trust.py --split dev [--limit 10] [--names Model1 fox] [--seed 0]
"""

from __future__ import annotations

import argparse
import glob
import os
import pickle
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT.parent / "shared" / "corpus"
KNOWN_WRONG = {"Model7"}  # the reference Pinocchio rig of Model7 (human template) is wrong


def _facing_rotation(facing: str) -> np.ndarray:
    from rigjax.orient import frame_rotation

    return frame_rotation("+y", facing)


def _sources_table(folder: Path):
    out = []
    for line in (folder / "SOURCES.md").read_text().splitlines():
        c = [x.strip() for x in line.split("|")]
        if len(c) > 9 and c[2] in ("humanoid", "quadruped"):
            objs = sorted(glob.glob(str(folder / c[1] / "*.bind.obj")))
            if objs:
                facing = c[8].split("/")[0].strip().lower()
                out.append((c[1], Path(objs[0]), "human" if c[2] == "humanoid" else "quadruped", facing))
    return out


def mesh_list(split: str):
    """[(name, path, template, facing)] of the split's meshes with a known orientation."""
    splits = tomllib.loads((ROOT / "configs" / "splits.toml").read_text())[split]
    out = []
    for rel in splits["meshes"]:
        p = CORPUS / rel
        stem = p.stem
        if rel.startswith(("pinocchio_demo/", "cosmic_blobs/")) or (
            rel.startswith("cc0_humans/") and "half" not in stem
        ):
            out.append((stem, p, "human", "+z"))
    for model in splits["rigged"]:
        cfg = ROOT / "configs" / "correspondence" / f"{model}.toml"
        if not cfg.exists():
            continue
        c = tomllib.loads(cfg.read_text())
        if c.get("up", "+y") != "+y" or c.get("template") not in ("human", "quadruped"):
            continue
        out.append((model, CORPUS / "rigged" / c["gt_mesh"], c["template"], c.get("facing", "+z")))
    extra = CORPUS / ("rigged_more" if split == "dev" else "rigged_test")
    if extra.exists():
        out += _sources_table(extra)
    return out


def load_cached(name, path, facing, cache: Path):
    """(normalized vertices, Discretization) of the mesh turned to the template frame."""
    from rigjax.mesh import load_mesh, mesh_from_arrays
    from rigjax.spheres import discretize

    f = cache / f"{name}.pkl"
    if f.exists():
        return pickle.loads(f.read_bytes())
    m = load_mesh(path)
    w = mesh_from_arrays(m.input_vertices @ _facing_rotation(facing).T, m.faces, source=str(path))
    out = (w.vertices, discretize(w))
    cache.mkdir(parents=True, exist_ok=True)
    f.write_bytes(pickle.dumps(out))
    return out


def plausible(names, joints) -> bool:
    """Coarse check of a rig in the template frame: l* at -x of r*, feet lowest; biped head
    highest; four-legged head in front of the tail."""
    J = dict(zip(names, joints))
    for n in names:
        if n.startswith("l") and "r" + n[1:] in J and not J[n][0] < J["r" + n[1:]][0]:
            return False
    feet = [J[n][1] for n in ("lfoot", "rfoot", "lhfoot", "rhfoot", "lffoot", "rffoot") if n in J]
    if max(feet) > np.sort(np.asarray(joints)[:, 1])[len(feet)] + 1e-9:
        return False
    if "tail" in J:
        return bool(J["head"][2] > J["tail"][2])
    return bool(J["head"][1] >= np.asarray(joints)[:, 1].max() - 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", choices=("dev", "test"), default="dev")
    ap.add_argument("--limit", type=int, default=0, help="only the first N meshes (0: all)")
    ap.add_argument("--names", nargs="*", help="only these meshes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=1, help="random frames per mesh")
    ap.add_argument("--cache", default="/tmp/rigjax-trust-cache")
    args = ap.parse_args()
    if not CORPUS.exists():
        sys.exit("needs ../shared/corpus")
    import rigjax  # noqa: F401
    from rigjax.errors import EmbeddingError, RigError
    from rigjax.orient import (
        angle_between,
        axis_rotations,
        cue_set,
        frame_cues,
        front_votes,
        orient,
        rotate_points,
        rotated_graph,
        yaw,
    )
    from rigjax.params import default_options
    from rigjax.search import discrete_embed
    from rigjax.skeleton import load_skeleton, reduce_skeleton
    from rigjax.template_select import rank_templates
    from rigjax.verdict import rig_signals, verdict

    SK = {k: load_skeleton(k) for k in ("human", "quadruped", "horse")}
    RED = {k: reduce_skeleton(v) for k, v in SK.items()}
    TYP = dict(default_options().template.typical_penalty)
    Qs = axis_rotations()
    rng = np.random.default_rng(args.seed)
    items = mesh_list(args.split)
    if args.names:
        items = [it for it in items if it[0] in args.names]
    if args.limit:
        items = items[: args.limit]
    o_ok = o_n = t_ok = t_n = 0
    times = []
    vrows = []  # (name, kind, label, status, reasons)
    print(f"{'mesh':32s} {'tmpl':5s} | orient err  front   s   | template ranking")
    for name, path, tmpl, facing in items:
        try:
            V0, disc = load_cached(name, path, facing, Path(args.cache))
        except (RigError, OSError) as e:
            print(f"{name:32s} load failed: {e}")
            continue
        g0 = disc.graph

        def embed(R, t, hints=None):
            try:
                return discrete_embed(rotated_graph(g0, R), RED[t], hints=hints, fallback=False)
            except EmbeddingError:
                return None

        # 1. orientation from a random frame
        line = f"{name:32s} {tmpl[:5]:5s} |"
        for _ in range(args.trials):
            Rin = yaw(rng.uniform(-20, 20)) @ Qs[rng.integers(24)]
            t0 = time.perf_counter()
            try:
                r = orient(rotated_graph(g0, Rin.T), RED[tmpl], rotate_points(V0, Rin.T))
                err = angle_between(r.R, Rin)
                times.append(time.perf_counter() - t0)
                o_ok += err < 30
                line += (
                    f" {err:6.1f} {'ok ' if err < 30 else 'BAD'} {r.front_score:+5.2f} {times[-1]:4.1f}s |"
                )
            except EmbeddingError:
                line += "   no fit             |"
            o_n += 1
        # 2. template choice (each template in its own best frame, from the true frame's graph)
        pens, per = {}, {}
        for t in RED:
            ps = [(e.penalty if (e := embed(Q, t)) is not None else np.inf) for Q in Qs]
            per[t] = ps
            pens[t] = float(min(ps))
        rank = rank_templates(pens)
        fam = lambda t: "human" if t == "human" else "quadruped"  # noqa: E731
        if np.isfinite(rank[0]["score"]):
            t_n += 1
            t_ok += fam(rank[0]["template"]) == tmpl
        line += " " + " ".join(f"{x['template'][:5]}={x['penalty']:.3f}" for x in rank)
        print(line, flush=True)
        # 3. verdict on right and wrong rigs
        other_fam = [x for x in rank if fam(x["template"]) != tmpl]
        gap_true = (other_fam[0]["penalty"] if other_fam else np.inf) - pens[tmpl]

        def judge(R, t, kind, hints=None, template_gap=None):
            m = embed(R, t, hints)
            if m is None:
                vrows.append((name, kind, "wrong" if kind != "true" else "fail", "error", ["nothing fits"]))
                return None
            mf = embed(yaw(180) @ R, t)
            c = frame_cues(
                SK[t].names, m.joints, rotate_points(V0, R), rotate_points(g0.centres, R), g0.radii
            )
            if mf is not None:
                cf = frame_cues(
                    SK[t].names,
                    mf.joints,
                    rotate_points(V0, yaw(180) @ R),
                    rotate_points(g0.centres, yaw(180) @ R),
                    g0.radii,
                )
                fs = sum(front_votes(c, m.penalty, cf, mf.penalty, cue_set(SK[t].names)).values())
            else:
                fs = float(len(cue_set(SK[t].names)))
            fam_R = [R, yaw(180) @ R]
            oth = min(
                [p for Q, p in zip(Qs, per[t]) if min(angle_between(Q, F) for F in fam_R) > 1e-6] or [np.inf]
            )

            def sd(P):
                return disc.field.value(rotate_points(P, R.T))

            s = rig_signals(
                SK[t].names,
                SK[t].parents,
                m.joints,
                rotate_points(V0, R),
                symmetric=SK[t].symmetric,
                signed_distance=sd,
                penalty=m.penalty,
                basis=m.basis,
                front_score=fs,
                axis_gap=oth - m.penalty,
                template_gap=template_gap,
                typical_penalty=TYP[t],
            )
            v = verdict(s)
            if kind == "true":
                label = "right" if (name not in KNOWN_WRONG and plausible(SK[t].names, m.joints)) else "wrong"
            else:
                label = "wrong"
            vrows.append((name, kind, label, v["status"], v["reasons"]))
            return m

        I = np.eye(3)
        base = judge(I, tmpl, "true", template_gap=gap_true)
        judge(yaw(180), tmpl, "flip")
        fam_I = [I, yaw(180)]
        k = min(
            [i for i, Q in enumerate(Qs) if min(angle_between(Q, F) for F in fam_I) > 1e-6],
            key=lambda i: per[tmpl][i],
        )
        judge(Qs[k], tmpl, "axis")
        other = "quadruped" if tmpl == "human" else "human"
        judge(I, other, "template", template_gap=-gap_true)
        if base is not None:
            J = dict(zip(SK[tmpl].names, base.joints))
            h = {"lhand": tuple(J["lfoot"])} if tmpl == "human" else {"tail": tuple(J["head"])}
            judge(I, tmpl, "hint", hints=h)
    print()
    print(
        f"orientation: {o_ok}/{o_n} recovered (error < 30 deg); search time per mesh "
        f"median {np.median(times) if times else float('nan'):.1f} s, "
        f"max {max(times) if times else float('nan'):.1f} s"
    )
    print(f"template: right family chosen {t_ok}/{t_n}")
    print("\nverdict (status doubtful or error = flagged):")
    print(f"{'rig kind':10s} {'label':6s} {'n':>4s} {'flagged':>8s}")
    kinds = sorted({(k, lab) for _, k, lab, _, _ in vrows})
    for k, lab in kinds:
        rows = [r for r in vrows if r[1] == k and r[2] == lab]
        fl = sum(r[3] != "ok" for r in rows)
        print(f"{k:10s} {lab:6s} {len(rows):4d} {fl:8d}")
    right = [r for r in vrows if r[2] == "right"]
    wrong = [r for r in vrows if r[2] == "wrong"]
    fa = sum(r[3] != "ok" for r in right)
    ca = sum(r[3] != "ok" for r in wrong)
    print(
        f"\ncatch rate {ca}/{len(wrong)} = {ca / max(len(wrong), 1):.2f}; "
        f"false alarms {fa}/{len(right)} = {fa / max(len(right), 1):.2f}"
    )
    for r in right:
        if r[3] != "ok":
            print(f"  false alarm: {r[0]}: {'; '.join(r[4])}")
    for r in wrong:
        if r[3] == "ok":
            print(f"  missed: {r[0]} {r[1]}")


if __name__ == "__main__":
    os.environ.setdefault("RIGJAX_QUIET", "1")
    main()
