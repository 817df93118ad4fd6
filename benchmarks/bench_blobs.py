"""Rig the 16 Cosmic Blobs bipeds and render a contact sheet to judge the embeddings by eye.

Model1..8 are dev, Model9..16 test (configs/splits.toml): this only evaluates, it tunes nothing.
Prints per model the discrete penalty, an automatic plausibility check (left joints at -x of their
right partners, feet lowest, head highest) and writes ``blobs.png`` (front views, skeleton drawn).

    python benchmarks/bench_blobs.py [--config weights.toml] [--out blobs.png] [--models 9 10 ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT.parent / "shared" / "corpus" / "cosmic_blobs"


def plausible(r) -> tuple[bool, str]:
    """Coarse checks of a human rig in its normalized frame (y up, facing +z, left at -x)."""
    J = r.joints_normalized
    idx = r.skeleton.index
    for a, b in (("lhand", "rhand"), ("lfoot", "rfoot"), ("lknee", "rknee"), ("lelbow", "relbow")):
        if not J[idx(a), 0] < J[idx(b), 0]:
            return False, f"{a} not left of {b}"
    if J[idx("head"), 1] < J[:, 1].max() - 1e-9:
        return False, "head not highest"
    feet = max(J[idx("lfoot"), 1], J[idx("rfoot"), 1])
    if feet > np.sort(J[:, 1])[3] + 1e-9:
        return False, "feet not lowest"
    return True, "ok"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config")
    ap.add_argument("--out", default="blobs.png")
    ap.add_argument("--models", nargs="*", type=int, default=list(range(1, 17)))
    args = ap.parse_args()
    if not CORPUS.exists():
        sys.exit("needs ../shared/corpus/cosmic_blobs")
    from PIL import Image, ImageDraw

    from rigjax import RigError, preview, rig

    tiles = []
    for k in args.models:
        name = f"Model{k}"
        split = "dev" if k <= 8 else "test"
        try:
            r = rig(CORPUS / f"{name}.obj", "human", config=args.config)
        except RigError as e:
            print(f"{name:8s} {split:4s} FAILED {e}")
            tiles.append((name, None))
            continue
        ok, why = plausible(r)
        print(f"{name:8s} {split:4s} penalty {r.report['discrete']['penalty']:.4f}  "
              f"total {r.report['timings']['total']:.2f} s  plausible={ok} ({why})", flush=True)
        im = preview.render_frames(
            r.vertices[None], r.mesh.faces, r.joints[None], r.parents, view=(5.0, -90.0), size=(320, 400)
        )[0]
        tiles.append((f"{name} ({split})", im))
    w, h = 320, 400
    cols = 8
    rows = (len(tiles) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    draw = ImageDraw.Draw(sheet)
    for i, (label, im) in enumerate(tiles):
        x, y = (i % cols) * w, (i // cols) * h
        if im is not None:
            sheet.paste(Image.fromarray(im).resize((w, h)), (x, y))
        draw.text((x + 8, y + 8), label if im is not None else f"{label}: FAILED", fill="black")
    sheet.save(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
