"""Start and drive the real ArduPlane SITL of ``../shared/ardupilot`` for the tests.

The bundle (an upstream ArduPlane 4.6.2 SITL binary with start/stop scripts) is looked up at
``$HAPGS_ARDUPILOT_DIR`` or ``<repo>/../shared/ardupilot``. Other people run SITL instances on
the same machine, so :func:`start_sitl` picks an instance number whose ports are all free
(TCP 5760/5762/5763 + 10·I, UDP 5501 + 10·I), retries on a collision, and gives every instance
a fresh working directory under the system temp dir. Clients connect to SERIAL1
(TCP 5762 + 10·I): with SPEEDUP > 1 a SERIAL0 client that stops reading can hang the SITL for
good (see the bundle's README); SERIAL1 does not.

:class:`Plane` is a small test-side helper over the project's own :class:`MavlinkLink`: set a
parameter and read it back, change mode, arm, wait for telemetry, fly the bundle's verified
take-off recipe into steady CRUISE.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from telemetry.link import open_link
from protocol.mavlink import mavlink

REPO = Path(__file__).resolve().parents[2]
MODE_MANUAL, MODE_FBWA, MODE_FBWB, MODE_CRUISE, MODE_TAKEOFF = 0, 5, 6, 7, 13


def bundle_dir() -> Path:
    """Where the ArduPlane SITL bundle is (``$HAPGS_ARDUPILOT_DIR`` or ``<repo>/../shared/ardupilot``)."""
    return Path(os.environ.get("HAPGS_ARDUPILOT_DIR") or REPO.parent / "shared" / "ardupilot")


def bundle_missing_reason() -> str | None:
    """Why the SITL cannot run here (None when it can)."""
    d = bundle_dir()
    for name in ("arduplane", "start_arduplane.sh", "stop_arduplane.sh", "plane.parm"):
        if not (d / name).exists():
            return f"ArduPlane SITL bundle not found: {d / name} missing (set HAPGS_ARDUPILOT_DIR)"
    return None


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def instance_ports_free(instance: int) -> bool:
    """True when TCP 5760/5762/5763 + 10·I and UDP 5501 + 10·I are all free."""
    base = 10 * instance
    return (all(_port_free(p + base, socket.SOCK_STREAM) for p in (5760, 5762, 5763))
            and _port_free(5501 + base, socket.SOCK_DGRAM))


@dataclass
class SitlInstance:
    """A running ArduPlane SITL: its instance number, working directory, pid and ports."""

    instance: int
    workdir: Path
    pid: int
    speedup: float

    @property
    def serial0_port(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def serial1_port(self) -> int:
        return 5762 + 10 * self.instance

    @property
    def serial2_port(self) -> int:
        return 5763 + 10 * self.instance

    @property
    def serial2_connection(self) -> str:
        """SERIAL2 (TCP 5763 + 10·I), for a second client beside the tests' own on SERIAL1."""
        return f"tcp:127.0.0.1:{self.serial2_port}"

    @property
    def connection(self) -> str:
        """pymavlink-style connection string of SERIAL1 (the safe one for clients)."""
        return f"tcp:127.0.0.1:{self.serial1_port}"

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join((self.workdir / "arduplane.log").read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self) -> None:
        """Stop it with the bundle's stop script (only our pid) and remove the working directory."""
        subprocess.run([str(bundle_dir() / "stop_arduplane.sh"), str(self.workdir)],
                       capture_output=True, timeout=30, check=False)
        shutil.rmtree(self.workdir, ignore_errors=True)


def start_sitl(*, speedup: float = 1.0, attempts: int = 12, extra_args: str = "") -> SitlInstance:
    """Start an ArduPlane SITL on a free instance number with a fresh working directory.

    Raises
    ------
    RuntimeError
        No instance could be started in ``attempts`` tries (with the last start script output).
    """
    script = bundle_dir() / "start_arduplane.sh"
    tried: set[int] = set()
    last_error = ""
    for _ in range(attempts):
        candidates = [i for i in range(1, 60) if i not in tried]
        instance = random.choice(candidates)
        tried.add(instance)
        if not instance_ports_free(instance):
            continue
        workdir = Path(tempfile.mkdtemp(prefix=f"hapgs-arduplane-{instance}-"))
        env = dict(os.environ, EXTRA_ARGS=extra_args)
        env.pop("SITL_HOME", None)
        proc = subprocess.run([str(script), str(workdir), str(instance), f"{speedup:g}"],
                              capture_output=True, text=True, timeout=60, env=env, check=False)
        if proc.returncode == 0:
            pid = int(proc.stdout.split()[0])
            return SitlInstance(instance, workdir, pid, speedup)
        last_error = (proc.stderr or proc.stdout).strip()
        subprocess.run([str(bundle_dir() / "stop_arduplane.sh"), str(workdir)], capture_output=True,
                       timeout=30, check=False)
        shutil.rmtree(workdir, ignore_errors=True)
    raise RuntimeError(f"could not start ArduPlane SITL in {attempts} attempts: {last_error}")


class Plane:
    """Test-side control of an ArduPlane over the project's MAVLink link (SERIAL1).

    Keeps the latest HEARTBEAT, ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, SYS_STATUS and a log of
    STATUSTEXT, SERVO_OUTPUT_RAW and NAMED_VALUE_INT messages (vehicle time stamps). It sends as
    hapgs does (``protocol.mavlink.GCS_SYSTEM_ID``) unless ``source_system`` says otherwise (the
    pilot's ground station is 255 = ArduPilot's SYSID_MYGCS, the only one whose RC override counts).
    """

    def __init__(self, sitl: SitlInstance, *, heartbeat_hz: float | None = None,
                 source_system: int | None = None) -> None:
        self.sitl = sitl
        self.source_system = source_system
        self.heartbeat_hz = heartbeat_hz or max(2.0, 2.0 * sitl.speedup)
        self.lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.texts: deque[tuple[float, str, int]] = deque(maxlen=2000)
        self.servo: deque[Any] = deque(maxlen=20000)
        self.attitude: deque[Any] = deque(maxlen=20000)
        self.named: deque[Any] = deque(maxlen=20000)
        self.params: dict[str, float] = {}
        self.link: Any = None
        self.connect()

    # -- link -------------------------------------------------------------------------
    def connect(self, timeout_s: float = 60.0) -> None:
        """(Re)connect to SERIAL1 and start our GCS heartbeat."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                link = (open_link(self.sitl.connection) if self.source_system is None
                        else open_link(self.sitl.connection, source_system=self.source_system))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.link = link
        link.subscribe(self._on_message)
        link.start_heartbeat(rate_hz=self.heartbeat_hz)
        self.wait(lambda: "HEARTBEAT" in self.latest, timeout_s=timeout_s, what="vehicle HEARTBEAT")

    def close(self) -> None:
        if self.link is not None:
            with contextlib.suppress(Exception):
                self.link.close()
            self.link = None

    def _on_message(self, received: Any) -> None:
        msg = received.msg
        if msg.get_srcSystem() != 1:
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT" and (msg.get_srcComponent() != 1 or msg.type == mavlink.MAV_TYPE_GCS):
            return
        with self.lock:
            self.latest[kind] = msg
            if kind == "STATUSTEXT":
                self.texts.append((time.monotonic(), str(msg.text), int(msg.severity)))
            elif kind == "SERVO_OUTPUT_RAW" and msg.port == 0:
                self.servo.append(msg)
            elif kind == "ATTITUDE":
                self.attitude.append(msg)
            elif kind == "NAMED_VALUE_INT":
                self.named.append(msg)
            elif kind == "PARAM_VALUE":
                self.params[str(msg.param_id)] = float(msg.param_value)

    def wait(self, condition: Callable[[], Any], *, timeout_s: float, what: str = "condition") -> Any:
        """Poll ``condition`` (every 10 ms) until truthy; its value, or AssertionError on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = condition()
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(0.01)

    def sim_wait(self, seconds: float) -> None:
        """Wait ``seconds`` of vehicle time (by the ATTITUDE stream's time_boot_ms)."""
        start = self.time_boot_ms()
        self.wait(lambda: self.time_boot_ms() - start >= seconds * 1000, timeout_s=seconds * 5 + 30,
                  what=f"{seconds} s of vehicle time")

    def time_boot_ms(self) -> int:
        att = self.latest.get("ATTITUDE")
        return int(att.time_boot_ms) if att is not None else 0

    def text_seen(self, needle: str, since: float = 0.0) -> str | None:
        with self.lock:
            return next((t for ts, t, _ in self.texts if ts >= since and needle in t), None)

    # -- commands -----------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> Any:
        """COMMAND_LONG and its COMMAND_ACK (any result); AssertionError when none arrives."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            with self.link.expect("COMMAND_ACK", condition=lambda m: m.command == command) as pending:
                self.link.send(mavlink.MAVLink_command_long_message(1, 1, command, attempt, *p))
            try:
                return pending.result(timeout_s=timeout_s).msg
            except TimeoutError:
                continue
        raise AssertionError(f"no COMMAND_ACK for command {command}")

    def set_param(self, name: str, value: float, *, timeout_s: float = 3.0) -> float:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the stored value."""
        for _ in range(4):
            with self.lock:
                self.params.pop(name, None)
            self.link.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), float(value),
                                                             mavlink.MAV_PARAM_TYPE_REAL32))
            try:
                self.wait(lambda: name in self.params, timeout_s=timeout_s, what=f"PARAM_VALUE {name}")
                return self.params[name]
            except AssertionError:
                continue
        raise AssertionError(f"parameter {name} not echoed")

    def get_param(self, name: str, *, timeout_s: float = 3.0) -> float:
        for _ in range(4):
            with self.lock:
                self.params.pop(name, None)
            self.link.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
            try:
                self.wait(lambda: name in self.params, timeout_s=timeout_s, what=f"PARAM_VALUE {name}")
                return self.params[name]
            except AssertionError:
                continue
        raise AssertionError(f"parameter {name} not readable")

    def message_interval(self, message_id: int, rate_hz: float) -> None:
        ack = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / rate_hz if rate_hz > 0 else -1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"SET_MESSAGE_INTERVAL {message_id}: {ack.result}"

    def streams(self, *, servo_hz: float = 50.0) -> None:
        """Ask for the telemetry the tests read (rates in vehicle time)."""
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0), (mavlink.MAVLINK_MSG_ID_VFR_HUD, 10.0),
                           (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
                           (mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, servo_hz)):
            self.message_interval(msg_id, hz)

    @property
    def mode(self) -> int | None:
        hb = self.latest.get("HEARTBEAT")
        return None if hb is None else int(hb.custom_mode)

    def set_mode(self, mode: int, *, timeout_s: float = 10.0) -> None:
        ack = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"mode {mode} refused: {ack.result}"
        self.wait(lambda: self.mode == mode, timeout_s=timeout_s, what=f"mode {mode}")

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and reconnect (the SITL re-executes in place)."""
        ack = self.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        self.close()
        with self.lock:
            self.latest.clear()
        time.sleep(0.5)
        self.connect()

    # -- flight -------------------------------------------------------------------------
    def take_off_to_cruise(self, *, timeout_s: float = 240.0) -> None:
        """The bundle's verified recipe: TAKEOFF to ~100 m, then CRUISE (22 m/s), steady."""
        deadline = time.monotonic() + timeout_s
        prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.wait(lambda: (s := self.latest.get("SYS_STATUS")) is not None
                  and s.onboard_control_sensors_health & prearm, timeout_s=timeout_s, what="pre-arm checks")
        self.set_mode(MODE_TAKEOFF)
        while True:
            ack = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                break
            assert time.monotonic() < deadline, "arming refused"
            self.sim_wait(1.0)
        self.wait(lambda: (g := self.latest.get("GLOBAL_POSITION_INT")) is not None and g.relative_alt > 97_000,
                  timeout_s=max(10.0, deadline - time.monotonic()), what="climb to 97 m")
        self.set_mode(MODE_CRUISE)
        self.wait_steady(timeout_s=max(10.0, deadline - time.monotonic()))

    def wait_steady(self, *, window_s: float = 4.0, timeout_s: float = 120.0) -> None:
        """Wait until pitch, roll and airspeed are steady over ``window_s`` of vehicle time."""
        start = time.monotonic()
        while True:
            with self.lock:
                att = list(self.attitude)
            t_end = att[-1].time_boot_ms if att else 0
            window = [a for a in att if a.time_boot_ms >= t_end - window_s * 1000]
            if window and t_end - window[0].time_boot_ms >= window_s * 900:
                roll = [math.degrees(a.roll) for a in window]
                pitch = [math.degrees(a.pitch) for a in window]
                if max(map(abs, roll)) < 5 and max(pitch) - min(pitch) < 3:
                    return
            if time.monotonic() - start > timeout_s:
                raise AssertionError("aircraft not steady")
            time.sleep(0.05)
