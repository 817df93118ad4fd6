"""The ``rigjax`` command line: rig | animate | demo | eval | learn.

Every failure prints one line on stderr and exits with a non-zero status; no traceback.
The stage modules (and so JAX) are imported inside the commands, not here, so that
``rigjax --help`` and argument errors answer at once.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .errors import RigError


def _start(release: bool = False) -> None:
    """What every computing command needs: the persistent compilation cache (on by default for
    the command line; ``RIGJAX_NO_CACHE=1`` turns it off). ``release``: give memory back after
    every stage of a rig (:func:`rigjax._cache.release_memory`; same results, a lower peak)."""
    # imports JAX: only once a command runs
    from ._cache import enable_compilation_cache, release_between_stages

    enable_compilation_cache()
    release_between_stages(release)


def _check_config_and_template(args) -> None:
    """``--config`` and ``--skeleton`` read without JAX: a bad one is a one-line error at once."""
    from .params import load_options
    from .skeleton import load_skeleton

    load_options(args.config)
    if args.skeleton != "auto":
        load_skeleton(args.skeleton)


def _precheck(args) -> None:
    """The cheap checks of one ``rig`` run, before JAX is imported: a wrong path, configuration,
    template or output folder is a one-line error at once."""
    from ._output import check_output_folder

    mesh = Path(args.mesh[0])
    if not mesh.exists():
        raise RigError(f"{mesh}: no such file")
    _check_config_and_template(args)
    check_output_folder(args.out)


def _precheck_batch(args) -> list[Path]:
    """The cheap checks of a batch, before JAX is imported: the output folder, ``--joints``, the
    meshes (a folder or pattern with none is a one-line error at once), the configuration and
    template. Returns the mesh paths."""
    from ._output import check_output_folder, expand_meshes

    check_output_folder(args.out)
    if args.joints:
        raise RigError("--joints gives the joints of one mesh: rig one mesh with it")
    meshes = expand_meshes(args.mesh)
    _check_config_and_template(args)
    return meshes


def _cmd_rig(args) -> int:
    from ._output import is_batch

    batch = is_batch(args.mesh)
    if batch:
        args.mesh = _precheck_batch(args)
    else:
        _precheck(args)
    _start(release=not batch)  # one rig: nothing it builds is needed after it
    if batch:
        return _rig_batch(args)
    args.mesh = args.mesh[0]
    from ._cache import release_memory
    from .io.pinocchio import read_skeleton_out
    from .params import default_options
    from .pipeline import rig
    from .skeleton import load_skeleton

    skeleton = args.skeleton
    joints = None
    if args.joints:
        joints, parents = read_skeleton_out(args.joints)
        names = default_options().template.candidates if skeleton == "auto" else [skeleton]
        fits = [s for s in map(load_skeleton, names) if tuple(int(p) for p in parents) == tuple(s.parents)]
        if not fits:
            raise RigError(
                f"{args.joints}: {len(parents)} joints whose parents match no skeleton of "
                f"{', '.join(names)}: pass the --skeleton it was made for"
            )
        skeleton = fits[0] if skeleton == "auto" else skeleton
    r = rig(
        args.mesh, skeleton, config=args.config, joints=joints, hints=_parse_hints(args.hint),
        beam_width=args.beam_width, rotate=_parse_rotate(args.rotate), up=args.up, forward=args.forward,
        verbose=not args.quiet,
    )
    release_memory(executables=True)  # saving computes with numpy only: a lower peak while it draws
    out = r.save(args.out)
    v = r.report.get("verdict", {})
    if v.get("status") == "doubtful":
        print(f"rigjax rig: warning: doubtful rig: {'; '.join(v['reasons'])}", file=sys.stderr)
    if not args.quiet:
        print(
            f"rigged {args.mesh} as {r.skeleton.name} in {r.report['timings']['total']:.2f} s -> {out}/",
            file=sys.stderr,
        )
    return 3 if args.strict and v.get("status") == "doubtful" else 0


def _rig_batch(args) -> int:
    """``rigjax rig`` with several meshes, a folder or a pattern: ``--out DIR/<stem>/`` each
    (``args.mesh``: the paths :func:`_precheck_batch` found)."""
    from .batch import rig_many

    rows = rig_many(
        args.mesh, args.out, jobs=args.jobs, scheduler=args.scheduler, skeleton=args.skeleton,
        config=args.config, hints=_parse_hints(args.hint), beam_width=args.beam_width,
        rotate=_parse_rotate(args.rotate), up=args.up, forward=args.forward, verbose=not args.quiet,
    )
    failed = [r["name"] for r in rows if r["status"] == "error"]
    doubtful = sum(r["status"] == "doubtful" for r in rows)
    summary = Path(args.out) / "summary.json"
    if failed:
        print(f"rigjax rig: error: {len(failed)} of {len(rows)} failed: {', '.join(failed)} (see {summary})",
              file=sys.stderr)
        return 1
    if not args.quiet:
        skipped = sum(bool(r.get("skipped")) for r in rows)
        print(f"rigged {len(rows)} meshes ({skipped} already done, {doubtful} doubtful) -> {summary}",
              file=sys.stderr)
    return 3 if args.strict and doubtful else 0


def _parse_hints(items: list[str] | None) -> dict | None:
    """``NAME=X,Y,Z[,R]`` (input coordinates) -> {name: (x, y, z) | ((x, y, z), r)}."""
    if not items:
        return None
    hints = {}
    for item in items:
        name, _, value = item.partition("=")
        try:
            nums = [float(v) for v in value.split(",")]
        except ValueError:
            nums = []
        if not name or len(nums) not in (3, 4):
            raise RigError(f"--hint {item!r}: expected NAME=X,Y,Z or NAME=X,Y,Z,RADIUS")
        hints[name] = tuple(nums) if len(nums) == 3 else (tuple(nums[:3]), nums[3])
    return hints


def _parse_rotate(values: list[str] | None):
    """``--rotate`` flags, applied in order: ``AXIS,DEG`` (x, y, z, -y ...) or ``X,Y,Z,DEG`` (any
    axis) -> one (3, 3) rotation, or None."""
    if not values:
        return None
    from .orient import parse_rotation  # imports JAX: only once a command runs

    try:
        return parse_rotation(values)
    except ValueError as e:
        raise RigError(f"--rotate: {e}") from None


def _int_at_least(low: int, what: str):
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if n < low:
            raise argparse.ArgumentTypeError(f"expected {what}, got {n}")
        return n

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_non_negative_int = _int_at_least(0, "an integer >= 0")


def _cmd_animate(args) -> int:
    _start()
    from .pipeline import load_rig, save_animation

    r = load_rig(args.rig_dir)
    out = save_animation(r, args.motion, args.out, frames=args.frames)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _cmd_demo(args) -> int:
    _start()
    from ._output import check_output_folder
    from .demo import run_demo

    check_output_folder(args.out)
    run_demo(Path(args.out), kind=args.kind, verbose=not args.quiet)
    return 0


def _cmd_eval(args) -> int:
    _start()
    from .evaluate import run_eval

    return run_eval(args.split, skeleton=args.skeleton, config=args.config, out=args.out,
                    jobs=args.jobs, scheduler=args.scheduler)


def _cmd_learn(args) -> int:
    _start()
    from .learn import run_learn

    run_learn(args.what, config=args.config, out=args.out, jobs=1 if args.jobs is None else args.jobs,
              scheduler=args.scheduler)
    return 0


def _batch_flags(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--jobs", type=_positive_int, default=None, metavar="N",
        help=f"worker processes for {what} (default: one per core; 1 = in this process)",
    )
    p.add_argument(
        "--scheduler", metavar="ADDRESS",
        help=f"run {what} on a Dask cluster (tcp://host:8786), or local:N for a LocalCluster of N "
        "workers (needs the cluster extra)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rigjax", description="Automatic rigging of 3D characters.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("rig", help="rig a mesh: skeleton.out, attachment.out, rig.glb, report.json")
    r.add_argument(
        "mesh", nargs="+",
        help="mesh file (.obj .off .ply .stl .glb .gltf); several, a folder or a glob pattern rig a "
        "batch into --out/<mesh stem>/ with --out/summary.json (resumable: done ones are skipped)",
    )
    r.add_argument(
        "--skeleton", default="auto",
        help="auto (default: the best built-in template) | human | quadruped | horse | centaur "
        "| a template .toml",
    )
    r.add_argument("--out", default="rigjax-out", help="output folder (default: rigjax-out)")
    r.add_argument("--config", help="TOML with penalty weights and stage overrides, or pinocchio2007 "
                   "(the 2007 method: the paper's weights, no learned joint placement)")
    r.add_argument("--joints", help="skeleton.out with joint positions: skip embedding and refinement")
    r.add_argument(
        "--beam-width", type=_non_negative_int, default=None, help="discrete search beam (0 = exact search)"
    )
    r.add_argument(
        "--rotate", metavar="AXIS,DEG", action="append",
        help="rotate the mesh before rigging: AXIS,DEG (x, y or z; e.g. y,-90 for a character facing +x) "
        "or X,Y,Z,DEG (any axis); repeatable, applied in order; outputs keep the mesh's frame",
    )
    r.add_argument(
        "--hint", action="append", metavar="NAME=X,Y,Z[,R]",
        help="pin a joint near a point (input coordinates), optionally within radius R; repeatable",
    )
    r.add_argument("--up", metavar="AXIS", help="the character's up axis (+x -x +y -y +z -z); default: found")
    r.add_argument("--forward", metavar="AXIS", help="the direction the character faces; default: found")
    r.add_argument(
        "--strict", action="store_true",
        help="exit with status 3 when the rig is doubtful (files are still written)",
    )
    _batch_flags(r, "a batch")
    r.add_argument("-q", "--quiet", action="store_true", help="no stage timings on stderr")
    r.set_defaults(func=_cmd_rig)

    a = sub.add_parser("animate", help="play a motion on a rig: animated .glb or a .gif preview")
    a.add_argument("rig_dir", help="a folder written by 'rigjax rig'")
    a.add_argument("motion", help="Pinocchio motion .txt or .bvh")
    a.add_argument("--out", required=True, help="FILE.glb or FILE.gif")
    a.add_argument(
        "--frames", type=_positive_int, default=None, help="number of frames to use (default: all)"
    )
    a.set_defaults(func=_cmd_animate)

    d = sub.add_parser("demo", help="rig and animate a built-in procedural character (no downloads)")
    d.add_argument("--out", default="rigjax-demo", help="output folder (default: rigjax-demo)")
    d.add_argument("--kind", default="biped", choices=["biped", "quadruped"])
    d.add_argument("-q", "--quiet", action="store_true")
    d.set_defaults(func=_cmd_demo)

    e = sub.add_parser("eval", help="rig a data split and print the evaluation table")
    e.add_argument("--split", default="dev", choices=["dev", "test"])
    e.add_argument("--skeleton", default=None, help="override the template of every model")
    e.add_argument("--config", help="TOML with penalty weights and stage overrides")
    e.add_argument("--out", help="write every row here: FILE.parquet (needs pyarrow), FILE.jsonl, else JSON")
    _batch_flags(e, "the models")
    e.set_defaults(func=_cmd_eval)

    lrn = sub.add_parser("learn", help="relearn penalty weights (a weights TOML) or the joint placement")
    lrn.add_argument("what", choices=["discrete", "refine", "placement"])
    lrn.add_argument("--config", required=True, help="configs/learn/*.toml")
    lrn.add_argument("--out", help="weights TOML to write (placement: a folder for <template>.toml)")
    lrn.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                     help="worker processes building the examples (default 1: in this process)")
    lrn.add_argument("--scheduler", metavar="ADDRESS",
                     help="build the examples on a Dask cluster (tcp://host:8786, or local:N)")
    lrn.set_defaults(func=_cmd_learn)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RigError as e:
        print(f"rigjax {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rigjax: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print(f"rigjax {args.command}: error: out of memory", file=sys.stderr)
        return 1
    except Exception as e:  # a bug, not bad input: still one line unless debugging
        if os.environ.get("RIGJAX_DEBUG"):
            raise
        print(
            f"rigjax {args.command}: internal error: {type(e).__name__}: {e} "
            "(set RIGJAX_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
