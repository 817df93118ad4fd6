"""Big meshes: stage times and peak memory of ``rigjax.rig`` on test.obj subdivided, vs the original.

test.obj (1,834 faces) is subdivided with ``trimesh.remesh.subdivide`` (4x faces each time) into a
temporary folder (never the repository): level 3 = 117,376 faces, 4 = 469,504, 5 = 1,878,016.
Each size is rigged in a fresh subprocess with the frame and skeleton given
(``rigjax.rig(mesh, "human", up="+y", forward="+z")``), so only the costs that depend on the
mesh's size are measured, then saved (``Rig.save``: glTF, OBJ, attachment, preview). The child
reports the pipeline's stage timings, the save, its wall clock and its peak RSS
(``resource.getrusage``); the parent prints them next to the original's figures from
``../shared/reference/pinocchio/timings-2026-12-15.txt`` (469,504 faces) and issue 13 (117k).
The persistent compilation cache is on, as for a user's ``rigjax rig``.

    python benchmarks/bench_big_mesh.py                  # levels 3 and 4
    python benchmarks/bench_big_mesh.py --levels 3 4 5 --timeout 1200
    python benchmarks/bench_big_mesh.py --decimation-error --levels 3 4   # what decimating costs

Above ``[skin] decimate_vertices`` vertices bone heat is solved on a decimated copy (level 5 here).
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
TEST_OBJ = SHARED / "corpus" / "pinocchio_demo" / "test.obj"
TIMINGS = SHARED / "reference" / "pinocchio" / "timings-2026-12-15.txt"
#: The original's wall clock (s) where the timings file has none: issue 13 (same machine class).
ORIGINAL_FROM_ISSUE = {117376: {"wall": 16.0}}
STAGES = (
    "import", "load", "discretize", "discretize.distfield", "discrete", "refine", "verdict", "attach",
    "total",
)


def original_figures() -> dict[int, dict[str, float]]:
    """``{faces: {"total", "attach", "wall", "peak_mib"}}`` of the original for the subdivided test.obj."""
    out = {k: dict(v) for k, v in ORIGINAL_FROM_ISSUE.items()}
    if TIMINGS.exists():
        text = TIMINGS.read_text()
        m = re.search(
            r"\(([\d,]+) faces.*?total ([\d.]+) s \(attach ([\d.]+) s\),"
            r"\s*#?\s*wall ([\d.]+) s, peak ([\d,]+) MiB",
            text, re.S,
        )
        if m:
            faces = int(m.group(1).replace(",", ""))
            out[faces] = {
                "total": float(m.group(2)), "attach": float(m.group(3)), "wall": float(m.group(4)),
                "peak_mib": float(m.group(5).replace(",", "")),
            }
    return out


def make_mesh(level: int, folder: Path) -> Path:
    """test.obj subdivided ``level`` times, written once into ``folder``."""
    import trimesh  # only the parent needs it

    path = folder / f"test_sub{level}.obj"
    if not path.exists():
        m = trimesh.load(str(TEST_OBJ), process=False, force="mesh")
        V, F = m.vertices, m.faces
        for _ in range(level):
            V, F = trimesh.remesh.subdivide(V, F)
        trimesh.Trimesh(V, F, process=False).export(str(path))
    return path


def child(path: str, save: bool) -> None:
    """Rig one mesh (stage timings on stderr) and print one JSON line of figures on stdout."""
    t0 = time.perf_counter()
    import rigjax
    from rigjax import pipeline  # noqa: F401  (the lazy package's heavy import, timed here)
    from rigjax._cache import enable_compilation_cache

    enable_compilation_cache()
    t_import = time.perf_counter() - t0
    r = rigjax.rig(path, "human", up="+y", forward="+z", verbose=True)
    out = {"import": t_import, **{k: float(v) for k, v in r.report["timings"].items()}}
    out["skin"] = r.report["skin"]["seconds"]
    out["faces"] = int(len(r.mesh.faces))
    out["vertices"] = int(r.mesh.n_vertices)
    if save:
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            r.save(Path(d) / "rig")
            out["save"] = time.perf_counter() - t
    out["wall"] = time.perf_counter() - t0
    out["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps(out), flush=True)


def decimation_error(folder: Path, levels: list[int]) -> None:
    """max / mean |dw| of the decimated solve against the full one ([skin] decimate_vertices).

    On test.obj (to 1/2 of its faces), the dev mesh Model1 (to 1/4) and test.obj subdivided
    ``levels`` times (to 1/4), each with the original's skeleton (``X_skeleton.out``) and the
    octree field, as the pipeline skins.
    """
    # Imported here: the parent of the timed runs stays free of JAX (the children time importing it).
    import dataclasses

    import numpy as np

    import rigjax  # noqa: F401
    from rigjax.field import build_distance_field
    from rigjax.io.pinocchio import read_skeleton_out
    from rigjax.mesh import load_mesh
    from rigjax.params import default_options
    from rigjax.skin import bone_heat

    ref = SHARED / "reference" / "pinocchio"
    cases = [("test", TEST_OBJ, "test", 0.5), ("Model1", SHARED / "corpus" / "cosmic_blobs" / "Model1.obj",
                                                "Model1", 0.25)]
    cases += [(f"test sub{lv}", make_mesh(lv, folder), "test", 0.25) for lv in levels]
    print(f"{'mesh':>10s} {'V':>7s} {'V coarse':>8s} {'max|dw|':>8s} {'mean|dw|':>9s} {'L1/vert':>8s} "
          f"{'same dom':>8s} {'full s':>7s} {'coarse s':>8s}")
    for name, path, skel, frac in cases:
        mesh = load_mesh(path)
        joints, parents = read_skeleton_out(ref / f"{skel}_skeleton.out")
        jn = mesh.to_normalized(joints)
        field = build_distance_field(mesh)
        p = default_options().skin
        t = time.perf_counter()
        W, _ = bone_heat(mesh, jn, parents, field=field, params=dataclasses.replace(p, decimate_vertices=0))
        t_full = time.perf_counter() - t
        n_coarse = max(1000, int(len(mesh.faces) * frac))
        coarse = dataclasses.replace(p, decimate_vertices=1, decimate_faces=n_coarse)
        t = time.perf_counter()
        Wd, rep = bone_heat(mesh, jn, parents, field=field, params=coarse)
        t_coarse = time.perf_counter() - t
        dw = np.abs(Wd - W)
        nc = rep.get("decimated", {}).get("vertices", mesh.n_vertices)
        same = (Wd.argmax(1) == W.argmax(1)).mean()
        print(f"{name:>10s} {mesh.n_vertices:7d} {nc:8d} {dw.max():8.4f} {dw.mean():9.2e} "
              f"{dw.sum(1).mean():8.4f} {same:8.4f} {t_full:7.2f} {t_coarse:8.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", type=int, nargs="*", default=[3, 4], help="subdivisions of test.obj")
    ap.add_argument("--folder", default=str(Path(tempfile.gettempdir()) / "rigjax-bigmesh"),
                    help="where the subdivided meshes are written (default: a folder under /tmp)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per size")
    ap.add_argument("--no-save", action="store_true", help="skip Rig.save")
    ap.add_argument("--decimation-error", action="store_true",
                    help="instead: the weight error of the decimated bone-heat solve vs the full one")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args.child, not args.no_save)
        return 0
    if not TEST_OBJ.exists():
        print(f"needs {TEST_OBJ} (reference data not present)", file=sys.stderr)
        return 1
    folder = Path(args.folder)
    folder.mkdir(parents=True, exist_ok=True)
    if args.decimation_error:
        decimation_error(folder, args.levels)
        return 0
    orig = original_figures()
    rows = []
    for level in args.levels:
        path = make_mesh(level, folder)
        cmd = [sys.executable, __file__, "--child", str(path)] + (["--no-save"] if args.no_save else [])
        print(f"== level {level}: {path}", file=sys.stderr, flush=True)
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=args.timeout)
        except subprocess.TimeoutExpired:
            rows.append((level, None, time.perf_counter() - t))
            print(f"   killed after {args.timeout:.0f} s", file=sys.stderr)
            continue
        lines = [x for x in p.stdout.splitlines() if x.startswith("{")]
        rows.append((level, json.loads(lines[-1]) if p.returncode == 0 and lines else None,
                     time.perf_counter() - t))
    head = " ".join(f"{s.replace('discretize.', ''):>9s}" for s in STAGES)
    orig_head = f"{'orig wall':>9s} {'attach':>7s} {'peak':>6s} {'ratio':>6s}"
    print(f"{'faces':>9s} {head} {'save':>7s} {'wall':>7s} {'peak MiB':>9s} | {orig_head}")
    for level, res, wall in rows:
        if res is None:
            print(f"level {level}: no result (failed or killed after {wall:.0f} s)")
            continue
        o = orig.get(res["faces"], {})
        ratio = f"{res['wall'] / o['wall']:6.2f}" if "wall" in o else "     -"
        cells = " ".join(f"{res.get(s, float('nan')):9.2f}" for s in STAGES)
        nan = float("nan")
        print(f"{res['faces']:9d} {cells} {res.get('save', nan):7.2f} {res['wall']:7.2f} "
              f"{res['peak_mib']:9.0f} | {o.get('wall', nan):9.1f} {o.get('attach', nan):7.1f} "
              f"{o.get('peak_mib', nan):6.0f} {ratio}")
        skin = " ".join(f"{k}={v:.2f}" for k, v in res["skin"].items())
        print(f"{'':9s} bone heat: {skin}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
