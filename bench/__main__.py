"""``python -m bench [--quick] [NAME ...]``: the benchmarks of issue 8, one JSON line each.

Run from the repository root with the project's interpreter, e.g.
``.venv/bin/python -m bench --quick``.  Each benchmark runs in a process of
its own (memory is measured per process; the end-to-end benchmark pins its
process to one CPU) and prints one line: name, figures, target, pass, quick
and the machine's 1-minute load when it ran.  Exit status 0 when every
benchmark run met its target, 1 otherwise.  Frames and logs are cached in
``$DCDIAG_BENCH_CACHE`` (default ``~/.cache/dcdiag-bench``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import time
from pathlib import Path

BENCHMARKS = ("startup", "pipeline", "end_to_end", "replay", "memory", "calibrate", "mqtt", "identify")
FREEZE_OPTION = ("memory",)  # the benchmarks that take --freeze (pipeline keeps freeze frames always)
ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description="The benchmarks of issue 8, one JSON line each.")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"benchmarks to run (default: all): {', '.join(BENCHMARKS)}")
    parser.add_argument("--quick", action="store_true", help="smaller runs: all of them within a minute")
    parser.add_argument("--freeze", action="store_true",
                        help="memory in a fault storm with freeze frames kept (pipeline keeps them always)")
    parser.add_argument("--child", metavar="NAME", help=argparse.SUPPRESS)  # one benchmark, in this process
    args = parser.parse_args(argv)
    unknown = set(args.names) - set(BENCHMARKS)
    if unknown:
        parser.error(f"no benchmark {', '.join(sorted(unknown))}; there are {', '.join(BENCHMARKS)}")
    if args.child:
        module = importlib.import_module(f"bench.{args.child}")
        extra = {"freeze": True} if args.freeze and args.child in FREEZE_OPTION else {}
        print(json.dumps(module.run(args.quick, **extra)), flush=True)
        return 0
    names = args.names or BENCHMARKS
    failed = 0
    started = time.perf_counter()
    for name in names:
        command = [sys.executable, "-m", "bench", "--child", name] + (["--quick"] if args.quick else []) + \
            (["--freeze"] if args.freeze else [])
        child = subprocess.run(command, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        lines = child.stdout.strip().splitlines()
        if child.returncode != 0 or not lines:
            line = {"name": name, "figures": {}, "target": "", "pass": False, "quick": args.quick,
                    "error": f"exit status {child.returncode}"}
        else:
            line = json.loads(lines[-1])
        failed += not line["pass"]
        print(json.dumps(line), flush=True)
    print(f"{len(names) - failed} of {len(names)} targets met "
          f"in {time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
