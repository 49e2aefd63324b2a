#!/usr/bin/env python3
"""Container health checks for hapgs (standard library only, no curl in the slim image).

``healthcheck.py api URL``
    Healthy when ``GET URL`` answers 200 within the timeout (the service's
    ``/api/v1/health``, which needs no token).

``healthcheck.py udp-out [--window-s S] [--min-datagrams N]``
    Healthy when this container's network namespace sent at least ``N`` UDP datagrams in
    the last ``S`` seconds (``Udp: OutDatagrams`` of ``/proc/net/snmp``). The SITL streams
    telemetry at hundreds of messages per second, so a stalled or dead SITL shows up here,
    and the check never opens a MAVLink connection of its own that could disturb the link.

Exit code 0 healthy, 1 unhealthy (what Docker's HEALTHCHECK expects); one line of reason.
"""

from __future__ import annotations

import argparse
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

SNMP = Path("/proc/net/snmp")


def check_api(url: str, *, timeout_s: float) -> tuple[bool, str]:
    """GET ``url``; healthy on HTTP 200. Returns (healthy, reason)."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:  # noqa: S310 (fixed URL)
            status = response.status
    except urllib.error.HTTPError as exc:
        return False, f"{url} answered HTTP {exc.code}"
    except (urllib.error.URLError, OSError) as exc:
        return False, f"{url} unreachable: {exc}"
    return status == 200, f"{url} answered HTTP {status}"


def udp_out_datagrams(snmp_text: str) -> int:
    """Parse ``Udp: OutDatagrams`` from the text of ``/proc/net/snmp``."""
    rows = [line.split() for line in snmp_text.splitlines() if line.startswith("Udp:")]
    if len(rows) < 2:
        raise ValueError("no Udp rows in /proc/net/snmp")
    header, values = rows[0], rows[1]
    return int(values[header.index("OutDatagrams")])


def check_udp_out(*, window_s: float, min_datagrams: int) -> tuple[bool, str]:
    """Healthy when at least ``min_datagrams`` UDP datagrams left within ``window_s`` seconds."""
    before = udp_out_datagrams(SNMP.read_text())
    time.sleep(window_s)
    sent = udp_out_datagrams(SNMP.read_text()) - before
    return sent >= min_datagrams, f"{sent} UDP datagrams sent in {window_s:g} s (need {min_datagrams})"


def main(argv: list[str] | None = None) -> int:
    """Run one check and return its exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="check", required=True)
    api = sub.add_parser("api")
    api.add_argument("url")
    api.add_argument("--timeout-s", type=float, default=3.0)
    udp = sub.add_parser("udp-out")
    udp.add_argument("--window-s", type=float, default=1.0)
    udp.add_argument("--min-datagrams", type=int, default=10)
    args = parser.parse_args(argv)
    if args.check == "api":
        healthy, reason = check_api(args.url, timeout_s=args.timeout_s)
    else:
        healthy, reason = check_udp_out(window_s=args.window_s, min_datagrams=args.min_datagrams)
    print(("healthy: " if healthy else "unhealthy: ") + reason)
    return 0 if healthy else 1


if __name__ == "__main__":
    sys.exit(main())
