"""Benchmark the ground-station API: latency under 50 concurrent clients, WebSocket fan-out.

Runs the real service (uvicorn, loopback, SQLite in a temporary directory, no vehicle) in a
background thread of this process and drives it with httpx / websockets clients from a
separate process (so client and server do not share a GIL).

- REST: ``--clients`` concurrent keep-alive connections, each looping over a mix of authenticated reads
  (catalogue, card, runs, audit) and state-changing posts (abort: audited, SQLite write). The
  baseline is ``GET /api/v1/health`` (no auth, no database) measured the same way in the same
  run, so the ratio shows the cost of auth + SQLite + serialisation.
- WebSocket: ``--ws-clients`` viewers on ``/api/v1/live``; the hub publishes messages stamped
  with ``time.time_ns()`` at ``--ws-rate`` Hz; we report delivery latency p50/p99 and loss.
- Abort: ``--aborts`` sequential ``POST /api/v1/abort`` against a service with the embedded SITL
  (telemetry flowing): HTTP round trip and the vehicle's ack latency after the first send.

Usage: ``python benchmarks/bench_api.py [--clients 50] [--requests 40] [--ws-clients 50]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import multiprocessing
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import uvicorn  # noqa: E402
import websockets  # noqa: E402

from groundstation.app.core.config import Settings  # noqa: E402
from groundstation.app.db import Database  # noqa: E402
from groundstation.app.main import create_app  # noqa: E402
from groundstation.app.services.tokens import TokenStore  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = min(len(ordered) - 1, max(0, int(round(q / 100 * (len(ordered) - 1)))))
    return ordered[k]


class Server:
    """uvicorn serving the app on 127.0.0.1:0 in a daemon thread."""

    def __init__(self, app) -> None:
        config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", ws="websockets-sansio",
                                lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "Server":
        self.thread.start()
        while not self.server.started:
            time.sleep(0.01)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


def rest_load_process(base: str, token: str, clients: int, requests: int, paths: list[tuple[str, str]]) -> tuple[list[float], float]:
    """Run :func:`rest_load` in this (child) process; returns latencies and wall time."""
    t0 = time.perf_counter()
    latencies = asyncio.run(rest_load(base, token, clients=clients, requests=requests, paths=paths))
    return latencies, time.perf_counter() - t0


class RawHttp:
    """A minimal HTTP/1.1 keep-alive client on asyncio streams (little client CPU per request,
    so the numbers measure the service rather than the load generator)."""

    def __init__(self, host: str, port: int, token: str) -> None:
        self.host, self.port, self.token = host, port, token
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def connect(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    async def request(self, method: str, path: str, body: bytes = b"") -> int:
        assert self.reader is not None and self.writer is not None
        head = (f"{method} {path} HTTP/1.1\r\nHost: {self.host}\r\nAuthorization: Bearer {self.token}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n")
        self.writer.write(head.encode() + body)
        status_line = await self.reader.readline()
        length = 0
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b""):
                break
            name, _, value = line.decode("latin-1").partition(":")
            if name.lower() == "content-length":
                length = int(value)
        await self.reader.readexactly(length)
        return int(status_line.split()[1])

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            await self.writer.wait_closed()


async def rest_load(base: str, token: str, *, clients: int, requests: int, paths: list[tuple[str, str]]) -> list[float]:
    """``clients`` connections, each warmed up once, then ``requests`` timed requests each."""
    host, port = base.removeprefix("http://").split(":")
    latencies: list[float] = []
    conns = [RawHttp(host, int(port), token) for _ in range(clients)]
    for conn in conns:
        await conn.connect()
        await conn.request("GET", "/api/v1/health")  # connection set-up is not what we measure
    body = json.dumps({"reason": "bench"}).encode()

    async def worker(k: int, conn: RawHttp) -> None:
        for i in range(requests):
            method, path = paths[(k + i) % len(paths)]
            t0 = time.perf_counter()
            status = await conn.request(method, path, body if method == "POST" else b"")
            latencies.append(time.perf_counter() - t0)
            if status >= 400:
                raise RuntimeError(f"{method} {path}: {status}")

    await asyncio.gather(*(worker(k, c) for k, c in enumerate(conns)))
    for conn in conns:
        await conn.close()
    return latencies


async def ws_readers(port: int, token: str, clients: int, ready, done) -> list[list[float]]:
    """Connect ``clients`` viewers, set ``ready``, collect bench messages until ``bench_end``."""
    received: list[list[float]] = [[] for _ in range(clients)]
    url = f"ws://127.0.0.1:{port}/api/v1/live?token={token}"
    conns = [await websockets.connect(url, max_queue=None) for _ in range(clients)]

    async def reader(k: int, ws) -> None:
        async for raw in ws:
            now = time.time_ns()
            msg = json.loads(raw)
            if msg.get("type") == "bench":
                received[k].append((now - msg["t_ns"]) / 1e6)
            elif msg.get("type") == "bench_end":
                return

    ready.set()
    await asyncio.wait_for(asyncio.gather(*(reader(k, ws) for k, ws in enumerate(conns))), timeout=120)
    for ws in conns:
        await ws.close()
    return received


def ws_readers_process(port: int, token: str, clients: int, ready, done) -> list[list[float]]:
    return asyncio.run(ws_readers(port, token, clients, ready, done))


def ws_fanout(pool, manager, port: int, token: str, services, *, clients: int, rate_hz: float, seconds: float) -> dict:
    """Publish stamped messages from a foreign thread (as the vehicle side does) to ``clients`` viewers."""
    ready, done = manager.Event(), manager.Event()
    pending = pool.apply_async(ws_readers_process, (port, token, clients, ready, done))
    if not ready.wait(60):
        raise RuntimeError("WebSocket clients did not connect")
    time.sleep(0.5)
    while services.live.clients < clients:
        time.sleep(0.05)
    payload = {"type": "bench", "v_tas_m_s": 10.0, "phi_deg": 0.1, "margins": {"v_o_min": 0.9, "v_o_max": 1.0}}
    sent, period = 0, 1.0 / rate_hz
    t_end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        services.live.publish({**payload, "t_ns": time.time_ns(), "seq": sent})
        sent += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
    time.sleep(0.5)
    services.live.publish({"type": "bench_end"})
    received = pending.get(timeout=120)
    all_lat = [v for r in received for v in r]
    expected = sent * clients
    return {"clients": clients, "sent": sent, "delivered": len(all_lat),
            "loss_pct": 100.0 * (1 - len(all_lat) / expected),
            "p50_ms": percentile(all_lat, 50), "p99_ms": percentile(all_lat, 99),
            "msgs_per_s": len(all_lat) / seconds}


async def abort_round_trips(base: str, token: str, count: int) -> list[tuple[float, float | None]]:
    """Sequential POST /abort: (HTTP round trip s, vehicle ack latency ms from the response)."""
    host, port = base.removeprefix("http://").split(":")
    reader, writer = await asyncio.open_connection(host, int(port))
    out = []
    body = b'{"reason": "bench"}'
    for _ in range(count):
        head = (f"POST /api/v1/abort HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {token}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n")
        t0 = time.perf_counter()
        writer.write(head.encode() + body)
        await reader.readline()
        length = 0
        while (line := await reader.readline()) not in (b"\r\n", b""):
            if line.lower().startswith(b"content-length:"):
                length = int(line.split(b":")[1])
        data = json.loads(await reader.readexactly(length))
        out.append((time.perf_counter() - t0, data.get("latency_ms")))
        await asyncio.sleep(0.05)
    writer.close()
    return out


def abort_process(base: str, token: str, count: int) -> list[tuple[float, float | None]]:
    return asyncio.run(abort_round_trips(base, token, count))


def bench_abort_with_sitl(context, count: int) -> None:
    """POST /abort against the embedded SITL: the whole path a test director's click takes."""
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), vehicle_mode="embedded")
        db = Database(settings.db_path)
        token = TokenStore(db).create("bench", "viewer")
        db.close()
        app = create_app(settings)
        with Server(app) as server, context.Pool(1) as pool:
            rows = pool.apply(abort_process, (f"http://127.0.0.1:{server.port}", token, count))
    http_ms = [r[0] * 1e3 for r in rows]
    ack_ms = [r[1] for r in rows if r[1] is not None]
    print(f"\nPOST /api/v1/abort with the embedded SITL (telemetry flowing), {count} sequential aborts")
    print(f"  HTTP round trip p50 {percentile(http_ms, 50):.2f} ms, p99 {percentile(http_ms, 99):.2f} ms; "
          f"vehicle ack after first send p50 {percentile(ack_ms, 50):.2f} ms, p99 {percentile(ack_ms, 99):.2f} ms; "
          f"acked {len(ack_ms)}/{count}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--requests", type=int, default=40, help="requests per client")
    parser.add_argument("--ws-clients", type=int, default=50)
    parser.add_argument("--ws-rate", type=float, default=50.0, help="published messages per second")
    parser.add_argument("--ws-seconds", type=float, default=4.0)
    parser.add_argument("--repeat", type=int, default=3, help="repeat each measurement, report the median")
    parser.add_argument("--aborts", type=int, default=50, help="aborts sent through the API to the SITL (0: skip)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the vehicle's STATUSTEXT warnings are not results

    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), vehicle_mode="off", live_rate_hz=10.0)
        db = Database(settings.db_path)
        token = TokenStore(db).create("bench", "director")
        db.close()
        app = create_app(settings)
        context = multiprocessing.get_context("spawn")  # the load runs in its own process (own GIL)
        with Server(app) as server, context.Pool(1) as pool, context.Manager() as manager:
            base = f"http://127.0.0.1:{server.port}"
            services = app.state.services
            mix = [("GET", "/api/v1/catalogue"), ("GET", "/api/v1/cards/first-flight"), ("GET", "/api/v1/runs"),
                   ("GET", "/api/v1/audit?limit=50"), ("GET", "/api/v1/catalogue/ail-121-left"),
                   ("POST", "/api/v1/abort")]
            rows = []
            for label, paths in (("baseline GET /health (no auth, no DB)", [("GET", "/api/v1/health")]),
                                 ("GET /catalogue", [("GET", "/api/v1/catalogue")]),
                                 ("POST /abort (audited write)", [("POST", "/api/v1/abort")]),
                                 ("mixed API", mix)):
                p50s, p99s, rates = [], [], []
                for _ in range(args.repeat):
                    lat, wall = pool.apply(rest_load_process, (base, token, args.clients, args.requests, paths))
                    p50s.append(percentile(lat, 50) * 1e3)
                    p99s.append(percentile(lat, 99) * 1e3)
                    rates.append(len(lat) / wall)
                rows.append((label, statistics.median(p50s), statistics.median(p99s), statistics.median(rates)))
            base_p50 = rows[0][1]
            load = os.getloadavg()[0]
            print(f"REST, {args.clients} concurrent keep-alive clients x {args.requests} requests, median of "
                  f"{args.repeat} runs (machine load average {load:.1f} on {os.cpu_count()} CPUs)")
            print(f"{'endpoint':42s} {'p50 ms':>8s} {'p99 ms':>8s} {'req/s':>8s} {'p50 / baseline':>15s}")
            for label, p50, p99, rate in rows:
                print(f"{label:42s} {p50:8.2f} {p99:8.2f} {rate:8.0f} {p50 / base_p50:15.2f}")
            results = [ws_fanout(pool, manager, server.port, token, services, clients=args.ws_clients,
                                 rate_hz=args.ws_rate, seconds=args.ws_seconds) for _ in range(args.repeat)]
            print(f"\nWebSocket fan-out: {args.ws_clients} clients, {args.ws_rate:.0f} msg/s published, "
                  f"median of {args.repeat} runs")
            print(f"  delivery latency p50 {statistics.median(r['p50_ms'] for r in results):.2f} ms, "
                  f"p99 {statistics.median(r['p99_ms'] for r in results):.2f} ms, "
                  f"{statistics.median(r['msgs_per_s'] for r in results):.0f} msgs/s delivered, "
                  f"loss {statistics.median(r['loss_pct'] for r in results):.2f} %")
    if args.aborts:
        bench_abort_with_sitl(multiprocessing.get_context("spawn"), args.aborts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
