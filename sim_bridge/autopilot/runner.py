"""Run a :class:`VehicleCore` on a transport, in real time or in lockstep.

An I/O thread always serves the link (FTP, parameters and commands are answered as they
arrive). Simulated time advances either

- in real time: the I/O thread steps the core whenever ``speedup × wall time`` has passed one
  control period (``speedup=10`` runs ten times faster than real time), or
- in lockstep (``lockstep=True``): only when the caller asks, with :meth:`SitlVehicle.run_for`
  / :meth:`SitlVehicle.step`, as fast as the machine allows.

Both modes call the same :meth:`VehicleCore.step`. In real time the clock has priority over
input: while a burst of datagrams is handled, the runner looks at the clock every
:data:`_TICK_CHECK_EVERY` datagrams and steps the ticks that are due, so a flood slows the
answers, never the simulation. Over UDP, a sender becomes a peer only through valid MAVLink
(:meth:`Transport.admit`, asked by :meth:`VehicleCore.receive`); peers the transport forgets
are forgotten by the core too (parser, FTP sessions).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from sim_bridge.api import Simulator
from sim_bridge.autopilot.transport import Transport
from sim_bridge.autopilot.vehicle import VehicleCore

__all__ = ["SitlVehicle"]

log = logging.getLogger(__name__)
_MAX_LAG_S = 0.5
_MAX_BATCH_TICKS = 10
_TICK_CHECK_EVERY = 16  # datagrams handled between two looks at the clock


class SitlVehicle:
    """The SITL autopilot on a socket.

    Parameters
    ----------
    sim : Simulator
        The aircraft model.
    connection : str
        Connection string (``udpin:127.0.0.1:14550``, ``tcpin:127.0.0.1:0``, ...).
    lockstep : bool
        Advance time only on :meth:`run_for`; otherwise real time × ``speedup``.
    speedup : float
        Real-time factor (> 0) of the real-time mode.
    core_options
        Passed to :class:`VehicleCore` (``recovery=...``).

    Examples
    --------
    >>> from sim_bridge.model import FlexibleHapSim   # doctest: +SKIP
    >>> with SitlVehicle(FlexibleHapSim(), "udpin:127.0.0.1:0", lockstep=True) as v:  # doctest: +SKIP
    ...     v.run_for(1.0)
    """

    def __init__(self, sim: Simulator, connection: str, *, lockstep: bool = False, speedup: float = 1.0,
                 **core_options: Any) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup={speedup} must be > 0")
        self.lockstep = lockstep
        self.speedup = float(speedup)
        if not lockstep:
            core_options.setdefault("link_clock_s", lambda: time.monotonic_ns() * 1e-9)
        self.core = VehicleCore(sim, **core_options)
        self.transport = Transport(connection)
        self.lock = threading.RLock()
        self.overruns = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_ns = 0
        self._tick0 = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        return self.transport.local_address

    def __enter__(self) -> "SitlVehicle":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Start the I/O (and, in real-time mode, the clock) thread."""
        if self._thread is not None:
            return
        self._t0_ns, self._tick0 = time.monotonic_ns(), self.core.tick
        self._thread = threading.Thread(target=self._loop, name="hapgs-sitl", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.transport.close()

    def _flush(self) -> None:
        with self.lock:
            frames = self.core.take_output()
        self.transport.send_routed(frames)

    def _loop(self) -> None:
        dt_ns = self.core.dt_s * 1e9 / self.speedup
        admit = self.transport.admit if self.transport.datagram else None
        while not self._stop.is_set():
            if self.lockstep:
                timeout = 0.05
            else:
                next_tick_ns = self._t0_ns + (self.core.tick - self._tick0 + 1) * dt_ns
                timeout = max(0.0, (next_tick_ns - time.monotonic_ns()) * 1e-9)
            try:
                chunks = self.transport.poll(min(timeout, 0.05))
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.warning("transport poll failed: %s", exc)
                continue
            for index, (peer, data) in enumerate(chunks):
                with self.lock:
                    self.core.receive(data, peer=peer, admit=admit)
                if not self.lockstep and index % _TICK_CHECK_EVERY == _TICK_CHECK_EVERY - 1:
                    self._run_due_ticks(dt_ns)  # a flood of input must not hold up the clock
            forgotten = self.transport.take_forgotten()
            if forgotten:
                with self.lock:
                    for peer in forgotten:
                        self.core.forget_peer(peer)
            if not self.lockstep:
                self._run_due_ticks(dt_ns)
            self._flush()

    def _run_due_ticks(self, dt_ns: float) -> None:
        due = int((time.monotonic_ns() - self._t0_ns) / dt_ns) + self._tick0
        if due - self.core.tick > _MAX_LAG_S * 1e9 / dt_ns:
            self.overruns += 1
            self._t0_ns, self._tick0 = time.monotonic_ns(), self.core.tick
            due = self.core.tick
        # a bounded batch, so input is read between batches even when the machine lags
        for _ in range(min(due - self.core.tick, _MAX_BATCH_TICKS)):
            with self.lock:
                self.core.step()
            self._flush()

    def step(self, ticks: int = 1) -> None:
        """Lockstep: advance ``ticks`` control periods now (also usable before :meth:`start`)."""
        for _ in range(ticks):
            with self.lock:
                self.core.step()
            self._flush()

    def run_for(self, seconds: float) -> None:
        """Lockstep: advance ``seconds`` of simulated time as fast as possible."""
        if not self.lockstep:
            raise RuntimeError("run_for needs lockstep=True (the real-time clock drives this vehicle)")
        self.step(int(round(seconds / self.core.dt_s)))
