"""The ``rigjax`` command line: rig | animate | demo | eval | learn."""

from __future__ import annotations

import argparse
import sys

from .errors import RigError


def _cmd_demo(args) -> int:
    from .skeleton import load_skeleton, reduce_skeleton

    red = reduce_skeleton(load_skeleton("human"))
    print(f"human skeleton: {red.full.n_joints} joints, {red.n_joints} after reduction")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rigjax", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="rig a built-in procedural character (no downloaded data)")
    d.add_argument("--out", default="rigjax-demo", help="output folder")
    d.set_defaults(func=_cmd_demo)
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


if __name__ == "__main__":
    sys.exit(main())
