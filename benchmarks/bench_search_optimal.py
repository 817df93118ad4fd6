"""The discrete search's optimality on dev meshes: a width-16 beam against the proved optimum, and
the figures that size the exact search's budget (``[embedding] exact_max_expansions``).

For each mesh (rigjax's own discretization, human skeleton, the packaged weights), in one process:

- ``beam16``: the penalty of the layered beam of width 16 (the old default, a heuristic);
- ``exact``: the penalty of the exact search (``beam_width = 0``) run with an unlimited budget
  (``--cap`` expansions, no time limit), and ``differ`` whether the beam missed it (other sites and
  a higher penalty);
- ``expanded``: states expanded until the optimum was proved: what the budget must cover;
- ``proof s`` / ``cpu s``: that proof's wall and process CPU seconds (after the single-joint table
  and the compiles), and ``us/exp`` = cpu s / expanded in microseconds (CPU time: less inflated by
  the other jobs on a shared machine than wall time);
- ``search s``: the whole exact ``discrete_embed`` call without compiles (table, seed beam, proof);
- ``default``: what stopped the default search (the packaged budget): ``proved``, ``expansions``
  or ``time`` (``[embedding] exact_time_limit`` > 0 only).

The summary gives the expansions the proofs needed, the seconds per expansion, and how many
expansions ``--seconds`` (default 5: the old time limit) buy at that rate. The load average is
printed before and after. Only dev data (``configs/splits.toml`` [dev] and the dev humanoids of
``rigged_more/``); a mesh of the test split is refused. ``--original-graphs`` uses the original's
sphere graphs of the 10 dev reference meshes instead (no discretization, seconds).

    .venv/bin/python benchmarks/bench_search_optimal.py [--meshes cosmic_blobs/Model1.obj ...]
        [--original-graphs] [--cap 2000000] [--seconds 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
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
    ap.add_argument("--cap", type=int, default=1 << 30, help="expansions of the 'unlimited' search")
    ap.add_argument("--seconds", type=float, default=5.0, help="a time budget to convert to expansions")
    args = ap.parse_args()
    splits = read_splits()
    red = reduce_skeleton(load_skeleton("human"))
    emb = default_options().embedding
    unlimited = dataclasses.replace(emb, exact_max_expansions=args.cap, exact_time_limit=0.0)
    if args.original_graphs:
        items = [(n, None) for n in splits["dev"]["reference"]]
    else:
        paths = args.meshes or dev_meshes(splits)
        check_dev(paths, splits)
        items = [(p, HUMANOIDS.get(p, "+z")) for p in paths]
    print(
        f"budget: {emb.exact_max_expansions} expansions, time limit {emb.exact_time_limit:g} s (0 = none); "
        f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores\n"
        f"{'mesh':58} {'n':>4} {'beam16':>8} {'exact':>8} {'differ':>6} {'expanded':>8} {'proof s':>8} "
        f"{'cpu s':>7} {'us/exp':>6} {'search s':>8} {'default':>10}",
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
        xr = x.report
        row.update(
            exact=x.penalty, differ=bool(differ), proof_seconds=xr["exact_seconds"],
            proof_cpu_seconds=xr["exact_cpu_seconds"], expanded=xr["exact_expanded"],
            proved=bool(xr["optimal"]), search_seconds=xr["search_seconds"],
            us_per_expansion=1e6 * xr["exact_cpu_seconds"] / max(xr["exact_expanded"], 1),
            default_optimal=None if d is None else bool(d.report["optimal"]),
            default_stopped_by="error" if d is None else d.report["stopped_by"],
            default_penalty=math.nan if d is None else d.penalty, load=os.getloadavg()[0],
        )  # fmt: skip
        rows.append(row)
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        print(
            f"{name:58} {g.n:4d} {row['beam16']:8.4f} {x.penalty:8.4f} {differ!s:>6} {row['expanded']:8d} "
            f"{row['proof_seconds']:8.3f} {row['proof_cpu_seconds']:7.3f} {row['us_per_expansion']:6.0f} "
            f"{row['search_seconds']:8.3f} {row['default_stopped_by']:>10}"
            + ("" if row["proved"] else " (not proved within --cap)"),
            flush=True,
        )
    done = [r for r in rows if "exact" in r]
    if done:
        summary(done, emb.exact_max_expansions, args.seconds)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


def summary(done: list[dict], budget: int, seconds: float) -> None:
    """The figures that size the budget: expansions per proof, seconds per expansion."""
    worst_t = max(done, key=lambda r: r["proof_seconds"])
    worst_x = max(done, key=lambda r: r["expanded"])
    need = sorted(r["expanded"] for r in done)
    # seconds per expansion: all proofs together (long proofs weigh most), and the median mesh
    busy = [r for r in done if r["expanded"] >= 1000]  # short proofs: timer and warm-up noise
    per_cpu = sum(r["proof_cpu_seconds"] for r in busy) / max(sum(r["expanded"] for r in busy), 1)
    per_wall = sum(r["proof_seconds"] for r in busy) / max(sum(r["expanded"] for r in busy), 1)
    med = statistics.median(r["us_per_expansion"] for r in busy) if busy else math.nan
    print(
        f"{len(done)} meshes: beam16 missed the optimum on {sum(r['differ'] for r in done)}; "
        f"worst proof {worst_t['proof_seconds']:.3f} s ({worst_t['mesh']}), "
        f"{worst_x['expanded']} expansions ({worst_x['mesh']}); default proved "
        f"{sum(bool(r['default_optimal']) for r in done)}/{len(done)}; python {sys.version.split()[0]}\n"
        f"expansions to the proof: median {statistics.median(need):.0f}, sorted {need}\n"
        f"meshes proved within {budget} expansions (the budget): "
        f"{sum(x <= budget for x in need)}/{len(need)}\n"
        f"seconds per expansion over the {len(busy)} proofs of >= 1000 expansions: "
        f"{1e6 * per_cpu:.0f} us CPU, "
        f"{1e6 * per_wall:.0f} us wall (median mesh {med:.0f} us CPU); {seconds:g} s of CPU = "
        f"{seconds / max(per_cpu, 1e-12):.0f} expansions; load average now {os.getloadavg()[0]:.2f}"
    )


if __name__ == "__main__":
    main()
