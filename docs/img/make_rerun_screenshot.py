"""Make ``docs/img/rerun.png``: a real screenshot of the Rerun web viewer showing a hapgs flight.

How the committed image was made (all traffic on 127.0.0.1)::

    cd /work/main
    .venv/bin/hapgs demo --out /tmp/rrdemo --manoeuvre ail-121-left --manoeuvre stab-13211-short-down
    .venv/bin/python docs/img/make_rerun_screenshot.py --mcap /tmp/rrdemo/data/recordings/flight-1.mcap

``hapgs demo`` normally writes ``/tmp/rrdemo/flight.rrd`` itself (pass it with ``--rrd``); when the
demo stops before that step, ``--mcap`` rebuilds the same ``.rrd`` from the flight's MCAP the way the
demo does (``telemetry.replay.replay_recording`` into ``RerunView(save)``, with its blueprint).

The script then

1. compacts the ``.rrd`` with ``rerun rrd optimize`` (the live logger writes ~1,700 small chunks; the
   software-rendered web viewer ingests the ~90 compacted chunks many times faster; same data),
2. serves it with ``rerun --serve-web --bind 127.0.0.1`` (gRPC proxy and web-viewer HTTP server),
3. opens the viewer in Debian's headless ``/usr/bin/chromium`` through Playwright, with WebGL on
   ANGLE/SwiftShader (software GL), every request to a host other than 127.0.0.1 aborted,
4. waits ``--wait-s`` seconds for the recording to load and takes a 1400x900 screenshot.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote, urlparse

REPO = Path(__file__).resolve().parents[2]
RERUN = REPO / ".venv" / "bin" / "rerun"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
    # WebGL2 through ANGLE on SwiftShader: the viewer renders on the CPU (it says "Software rasterizer").
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_for_port(port: int, *, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:.0f} s")


def rrd_from_mcap(mcap: Path, rrd: Path) -> None:
    """Write the demo's Rerun recording (data plus blueprint) for one flight MCAP file."""
    sys.path.insert(0, str(REPO))
    from telemetry.replay import replay_recording
    from telemetry.rerun_view import RerunView, parse_rerun_mode

    report = replay_recording(mcap, view=RerunView(parse_rerun_mode(["save", str(rrd)])), speed=0)
    print(f"{rrd}: {report.frames} frames, {report.duration_s:.1f} s of flight", flush=True)


def screenshot(rrd: Path, out: Path, *, wait_s: float, width: int = 1400, height: int = 900) -> None:
    """Serve ``rrd`` on loopback with Rerun's web viewer and save a PNG of it to ``out``."""
    from playwright.sync_api import sync_playwright

    grpc_port, web_port = _free_port(), _free_port()
    server = subprocess.Popen(
        [str(RERUN), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
         "--web-viewer-port", str(web_port), str(rrd)],
        start_new_session=True,  # the Python wrapper execs a child binary: stop the whole group
    )
    try:
        _wait_for_port(web_port, timeout_s=30.0)
        _wait_for_port(grpc_port, timeout_s=30.0)
        proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        url = f"http://127.0.0.1:{web_port}/?url={quote(proxy, safe='')}"

        def loopback_only(route) -> None:
            request_url = route.request.url
            if request_url.startswith(("data:", "blob:")) or urlparse(request_url).hostname == "127.0.0.1":
                route.continue_()
            else:
                route.abort()

        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.route("**/*", loopback_only)
            page.goto(url)
            print(f"viewer at {url}; waiting {wait_s:.0f} s for the recording to load", flush=True)
            page.wait_for_timeout(wait_s * 1000)  # not time.sleep: the route handler must keep running
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out), timeout=120_000)  # the page is slow on a software renderer
            browser.close()
        print(f"wrote {out}", flush=True)
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--rrd", type=Path, help="a hapgs .rrd (for example DIR/flight.rrd of hapgs demo)")
    source.add_argument("--mcap", type=Path, help="a flight MCAP file; the .rrd is built from it first")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "img" / "rerun.png")
    parser.add_argument("--wait-s", type=float, default=120.0, help="seconds to let the viewer load (default 120)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="rerun-shot-") as tmp:
        rrd = args.rrd
        if rrd is None:
            rrd = Path(tmp) / "flight.rrd"
            rrd_from_mcap(args.mcap, rrd)
        optimized = Path(tmp) / "flight-optimized.rrd"
        subprocess.run([str(RERUN), "rrd", "optimize", str(rrd), "-o", str(optimized)], check=True,
                       stderr=subprocess.DEVNULL)
        screenshot(optimized, args.out, wait_s=args.wait_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
