"""The discrete search's optimality on dev meshes: a width-16 beam against the proved optimum.

For each mesh (rigjax's own discretization, human skeleton, the packaged weights), in one process:

- ``beam16``: the penalty of the layered beam of width 16 (the old default, a heuristic);
- ``exact``: the penalty of the exact search (``beam_width = 0``) run with an unlimited budget, and
  ``differ`` whether the beam missed it (other sites and a higher penalty);
- ``proof s`` / ``expanded``: the exact search's seconds (after the single-joint table and the
  compiles) and states expanded until the optimum was proved: what the budget
  (``[embedding] exact_max_expansions`` / ``exact_time_limit``) must cover;
- ``search s``: the whole exact ``discrete_embed`` call without compiles (table, seed beam, proof);
- ``optimal``: whether the default search (the packaged budget) proved its result.

Only dev data (``configs/splits.toml`` [dev] and the dev humanoids of ``rigged_more/``); a mesh of
the test split is refused. ``--original-graphs`` uses the original's sphere graphs of the 10 dev
reference meshes instead (no discretization, seconds).

    .venv/bin/python benchmarks/bench_search_optimal.py [--meshes cosmic_blobs/Model1.obj ...]
        [--original-graphs] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from rigjax._config import splits as read_splits
from rigjax.errors import EmbeddingError
from rigjax.geometry import rotation_about_axis
from rigjax.graph import graph_from_edges
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.params import default_options
from rigjax.search import discrete_embed
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize

SHARED = Path(__file__).resolve().parent.parent.parent / "shared"
CORPUS = SHARED / "corpus"
REF = SHARED / "reference" / "pinocchio"
#: The 14 humanoids of rigged_more/ (dev; SOURCES.md) and their facing axis when it is not +z.
HUMANOIDS = {
    "rigged_more/gdquest_mannequiny/mannequiny.bind.obj": "+z",
    "rigged_more/godot_platformer_robot/player.bind.obj": "+z",
    "rigged_more/kaykit_knight/Knight.bind.obj": "+z",
    "rigged_more/quaternius_astronaut_bee/Astronaut_BarbaraTheBee-transformed.bind.obj": "+z",
    "rigged_more/quaternius_banana/Banana.bind.obj": "+x",
    "rigged_more/quaternius_knight/KnightCharacter.bind.obj": "+z",
    "rigged_more/quaternius_man_2017/Animated_Human.bind.obj": "+x",
    "rigged_more/quaternius_men_farmer/Farmer.bind.obj": "+z",
    "rigged_more/quaternius_men_swat/Swat.bind.obj": "+z",
    "rigged_more/quaternius_platformer_character/Character.bind.obj": "+z",
    "rigged_more/quaternius_space_enemy_large/Enemy_Large-transformed.bind.obj": "+z",
    "rigged_more/quaternius_woman_2017/Animated_Woman.bind.obj": "+x",
    "rigged_more/quaternius_women_medieval/Medieval.bind.obj": "+z",
    "rigged_more/quaternius_women_soldier/Soldier.bind.obj": "+z",
}
HUMAN_FOLDERS = ("pinocchio_demo/", "cosmic_blobs/", "cc0_humans/")


def dev_meshes(splits) -> list[str]:
    """The human-like dev meshes: the [dev] meshes of the human folders, then the humanoids."""
    return [m for m in splits["dev"]["meshes"] if m.startswith(HUMAN_FOLDERS)] + list(HUMANOIDS)


def check_dev(paths, splits) -> None:
    test = set(splits["test"]["meshes"])
    test_rigged = set(splits["test"].get("rigged", []))
    for p in paths:
        top = p.split("/")[0]
        if p in test or top in ("rigged_test", "modelsresource") or top in test_rigged:
            raise SystemExit(f"{p} is in the test split: measure the search budget on dev data only")


def graph_of(rel: str, facing: str):
    """The sphere graph of a mesh (rigjax's discretization), the mesh turned to face +z."""
    mesh = load_mesh(CORPUS / rel)
    if facing == "+x":  # a quarter turn about +y takes +x to +z
        R = rotation_about_axis([0.0, 1.0, 0.0], -math.pi / 2)
        mesh = mesh_from_arrays(np.asarray(mesh.vertices) @ R.T, mesh.faces, source=rel)
    return discretize(mesh).graph


def original_graph(name: str):
    S = np.loadtxt(REF / f"{name}_spheres.txt")
    E = np.loadtxt(REF / f"{name}_graph_edges.txt", dtype=int)
    return graph_from_edges(S[:, :3], S[:, 3], E)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="*", default=None, help="paths relative to shared/corpus")
    ap.add_argument("--original-graphs", action="store_true", help="the 10 reference meshes' own graphs")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args()
    splits = read_splits()
    red = reduce_skeleton(load_skeleton("human"))
    emb = default_options().embedding
    unlimited = dataclasses.replace(emb, exact_max_expansions=1 << 30, exact_time_limit=86400.0)
    if args.original_graphs:
        items = [(n, None) for n in splits["dev"]["reference"]]
    else:
        paths = args.meshes or dev_meshes(splits)
        check_dev(paths, splits)
        items = [(p, HUMANOIDS.get(p, "+z")) for p in paths]
    print(
        f"budget: {emb.exact_max_expansions} expansions, {emb.exact_time_limit:g} s\n"
        f"{'mesh':58} {'n':>4} {'beam16':>8} {'exact':>8} {'differ':>6} {'proof s':>8} "
        f"{'expanded':>8} {'search s':>8} {'optimal':>7}",
        flush=True,
    )
    rows = []
    for name, facing in items:
        t0 = time.perf_counter()
        g = original_graph(name) if facing is None else graph_of(name, facing)
        t_disc = time.perf_counter() - t0
        row = dict(mesh=name, n=g.n, discretize_seconds=t_disc)
        try:
            b = discrete_embed(g, red, beam_width=16)
            row["beam16"] = b.penalty
        except EmbeddingError:
            b, row["beam16"] = None, math.nan
        try:
            x = discrete_embed(g, red, params=unlimited)
        except EmbeddingError as e:
            t = time.perf_counter() - t0 - t_disc
            row.update(error=str(e), proof_seconds=t)
            print(f"{name:58} {g.n:4d} no embedding ({t:.2f} s): {e}", flush=True)
            rows.append(row)
            continue
        try:
            d = discrete_embed(g, red)
        except EmbeddingError as e:  # out of budget before any embedding was found
            d = None
            print(f"  default search: {e}", flush=True)
        differ = b is None or (not np.array_equal(b.sites, x.sites) and b.penalty > x.penalty + 1e-12)
        row.update(
            exact=x.penalty, differ=bool(differ), proof_seconds=x.report["exact_seconds"],
            expanded=x.report["exact_expanded"], proved=bool(x.report["optimal"]),
            search_seconds=x.report["search_seconds"],
            default_optimal=None if d is None else bool(d.report["optimal"]),
            default_penalty=math.nan if d is None else d.penalty,
        )  # fmt: skip
        rows.append(row)
        print(
            f"{name:58} {g.n:4d} {row['beam16']:8.4f} {x.penalty:8.4f} {differ!s:>6} "
            f"{row['proof_seconds']:8.3f} {row['expanded']:8d} {row['search_seconds']:8.3f} "
            f"{'error' if d is None else str(d.report['optimal']):>7}",
            flush=True,
        )
    done = [r for r in rows if "exact" in r]
    if done:
        worst_t = max(done, key=lambda r: r["proof_seconds"])
        worst_x = max(done, key=lambda r: r["expanded"])
        print(
            f"{len(done)} meshes: beam16 missed the optimum on {sum(r['differ'] for r in done)}; "
            f"worst proof {worst_t['proof_seconds']:.3f} s ({worst_t['mesh']}), "
            f"{worst_x['expanded']} expansions ({worst_x['mesh']}); default proved "
            f"{sum(bool(r['default_optimal']) for r in done)}/{len(done)}; python {sys.version.split()[0]}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
