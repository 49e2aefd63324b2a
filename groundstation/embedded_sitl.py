"""The SITL aircraft of ``hapgs serve`` without ``--mavlink``: a child process on a loopback port.

:class:`SitlProcess` starts ``python -m groundstation.embedded_sitl`` (the flight model and
the autopilot emulator, :class:`sim_bridge.autopilot.runner.SitlVehicle`, listening on
``udpin:127.0.0.1:0``), reads the port it chose from its first line and leaves it running. In
a process of its own the aircraft keeps real time whatever load the service carries, and it
keeps flying while the service's safety process restarts (as a real aircraft would). The
child ends when its standard input ends, so it never outlives the service, even a killed one.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

__all__ = ["SitlProcess", "main"]


class SitlProcess:
    """The embedded SITL in a child process.

    Parameters
    ----------
    speedup : float
        Real-time factor (1 = real time).
    seed : int
        Seed of sensor noise and turbulence.
    turbulence : bool
        Light Dryden turbulence (default calm air).
    start_timeout_s : float
        How long to wait for the child's address line, s.
    signing_key_file : path, optional
        The vehicle starts with this MAVLink 2 signing key set up (as one whose key is in
        storage); only the path is passed to the child.
    """

    def __init__(self, *, speedup: float = 1.0, seed: int = 0, turbulence: bool = False,
                 start_timeout_s: float = 60.0, signing_key_file: str | os.PathLike | None = None) -> None:
        from groundstation.safety.process import IGNORE_SIGINT_THEN_RUN

        args = [sys.executable, "-c", IGNORE_SIGINT_THEN_RUN.format(module="groundstation.embedded_sitl"),
                "--speedup", repr(float(speedup)),
                "--seed", str(int(seed))]
        if turbulence:
            args.append("--turbulence")
        if signing_key_file is not None:
            args += ["--signing-key-file", os.fspath(signing_key_file)]
        root = str(Path(__file__).resolve().parents[1])
        path = os.environ.get("PYTHONPATH", "")
        env = dict(os.environ, MAVLINK20="1", PYTHONPATH=root + (os.pathsep + path if path else ""))
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        line: list[bytes] = []
        reader = threading.Thread(target=lambda: line.append(self._proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(start_timeout_s)
        text = line[0].decode(errors="replace").split() if line else []
        if len(text) != 3 or text[0] != "SITL":
            self.close()
            raise RuntimeError(f"the embedded SITL did not start (first line {text!r})")
        self.local_address = (text[1], int(text[2]))

    @property
    def pid(self) -> int:
        """Process id of the SITL."""
        return self._proc.pid

    def close(self, timeout_s: float = 10.0) -> None:
        """End the SITL (its standard input ends) and wait for it."""
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()


def main(argv: list[str] | None = None) -> int:
    """The child: fly the SITL on ``udpin:127.0.0.1:0`` until standard input ends or SIGTERM."""
    parser = argparse.ArgumentParser(prog="python -m groundstation.embedded_sitl")
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--turbulence", action="store_true")
    parser.add_argument("--signing-key-file", default=None)
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group; the service ends us
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s sitl %(name)s: %(message)s")
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim

    signing_key = None
    if args.signing_key_file is not None:
        from protocol.signing import load_key_file

        signing_key = load_key_file(args.signing_key_file)
    vehicle = SitlVehicle(FlexibleHapSim(dt_s=0.01, seed=args.seed, turbulence=args.turbulence),
                          "udpin:127.0.0.1:0", speedup=args.speedup, signing_key=signing_key)
    vehicle.start()
    host, port = vehicle.local_address
    sys.stdout.write(f"SITL {host} {port}\n")
    sys.stdout.flush()

    def lifeline() -> None:
        try:  # the raw descriptor: a buffered read would hold a lock the interpreter's exit needs
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        stop.set()

    threading.Thread(target=lifeline, name="sitl-lifeline", daemon=True).start()
    try:
        stop.wait()
    finally:
        vehicle.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
