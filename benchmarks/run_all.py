#!/usr/bin/env python3
"""Run every hapgs benchmark in one go: ``python benchmarks/run_all.py [--quick]``.

Benchmarks are not tests: they print medians of several runs and ratios against a
baseline measured in the same run (bare pymavlink parsing and packing, the no-auth health
endpoint, the bare command loop). Each one runs in its own process, one after another, so
they do not disturb each other; the output of each is printed as it comes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

FULL = [
    ("model", ["bench_model.py"]),
    ("sitl", ["bench_sitl.py", "--runs", "5", "--seconds", "5"]),
    ("sitl_flood", ["bench_sitl_flood.py", "--runs", "3"]),
    ("telemetry", ["bench_telemetry.py", "--runs", "3"]),
    ("abort", ["bench_abort.py"]),
    ("api", ["bench_api.py"]),
    ("safety", ["bench_safety.py", "--repeat", "3"]),
    ("console-abort", ["bench_console_abort.py", "--repeat", "3"]),
    ("sysid", ["bench_sysid.py", "--runs", "3"]),
    ("identification", ["bench_identification.py", "--runs", "3"]),
]
QUICK = [
    ("model", ["bench_model.py"]),
    ("sitl", ["bench_sitl.py", "--runs", "3", "--seconds", "3"]),
    ("sitl_flood", ["bench_sitl_flood.py", "--runs", "1", "--window-s", "4"]),
    ("telemetry", ["bench_telemetry.py", "--quick", "--runs", "1"]),
    ("abort", ["bench_abort.py", "--trials", "60", "--markers", "300"]),
    ("api", ["bench_api.py", "--requests", "10", "--repeat", "1"]),
    ("safety", ["bench_safety.py", "--repeat", "1", "--envelope-trials", "15", "--post-trials", "30"]),
    ("console-abort", ["bench_console_abort.py", "--repeat", "1", "--trials", "10"]),
    ("sysid", ["bench_sysid.py", "--runs", "1"]),
    ("identification", ["bench_identification.py", "--runs", "1"]),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (minutes instead of ~15 minutes)")
    parser.add_argument("--only", action="append", choices=[name for name, _ in FULL],
                        help="run only this benchmark (repeatable)")
    args = parser.parse_args(argv)
    env = dict(os.environ, MAVLINK20="1")
    failed = []
    for name, cmd in QUICK if args.quick else FULL:
        if args.only and name not in args.only:
            continue
        print(f"\n===== {name}: python benchmarks/{' '.join(cmd)}", flush=True)
        started = time.monotonic()
        code = subprocess.run([sys.executable, str(HERE / cmd[0]), *cmd[1:]], env=env).returncode
        print(f"===== {name}: exit {code}, {time.monotonic() - started:.0f} s", flush=True)
        if code != 0:
            failed.append(name)
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
