"""The ``cadence`` command line."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cadence", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the end-to-end demo on the bundled real data")
    demo.add_argument("--out", default="demo-output", help="folder for the figures and summary")
    bench = sub.add_parser("bench", help="benchmarks: profile | paper")
    bench.add_argument("suite", choices=["profile", "paper"])
    bench.add_argument("rest", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    if args.command == "demo":
        from service.demo import run_demo

        return run_demo(args.out)
    if args.command == "bench":
        if args.suite == "profile":
            from benchmarks.profile import main as profile_main

            return profile_main(args.rest)
        from benchmarks.paper import main as paper_main

        return paper_main(args.rest)
    return 2


if __name__ == "__main__":
    sys.exit(main())
