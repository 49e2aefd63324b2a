"""Install the hapgs onboard player on an ArduPilot autopilot over MAVLink (docs/ardupilot.md).

:func:`install_player` uploads the Lua script and its modules with the project's MAVLink FTP
client (checking every file's CRC32 as the autopilot computes it), creates the table directory
``/hapgs``, sets the parameters the player needs (``SCR_ENABLE``, optionally
``SCHED_LOOP_RATE`` and ``SCR_HEAP_SIZE``), reboots the autopilot, reconnects and waits until
the script announces itself with the version that was sent (STATUSTEXT ``HPG: player X ready``
or NAMED_VALUE_INT ``PLY_VER``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocol.mavlink import mavlink

from .errors import LinkLost, VehicleError

__all__ = ["InstallReport", "install_player", "set_parameter", "read_parameter", "configure_player",
           "parameter_differences", "MIN_HEAP_BYTES", "version_int"]

#: Smallest SCR_HEAP_SIZE the player is installed with. Measured on the (64-bit) SITL: 138 kB in
#: use idle (24 kB of it ArduPilot's own scripting state), up to 196 kB while verifying a 224 kB
#: sweep table; at the SITL's default 204,800 B that verification ran out of heap (the player
#: refused it, reason 7). See docs/ardupilot.md.
MIN_HEAP_BYTES = 262_144
_SCRIPT_DIRECTORIES = ("/scripts", "/scripts/modules", "/scripts/modules/hapgs")


def version_int(version: str) -> int:
    """``"x.y.z"`` as the ``PLY_VER`` integer ``x·10000 + y·100 + z``."""
    major, minor, patch = (int(x) for x in version.split("."))
    return major * 10000 + minor * 100 + patch


@dataclass
class InstallReport:
    """What the installer did: files (remote path, bytes, CRC32), parameters set, the announcement."""

    files: list[tuple[str, int, int]] = field(default_factory=list)
    parameters: dict[str, float] = field(default_factory=dict)
    version: str = ""
    announcement: str = ""
    upload_s: float = 0.0
    reboot_to_ready_s: float = 0.0


def set_parameter(link: Any, name: str, value: float, *, target_system: int = 1, target_component: int = 1,
                  timeout_s: float = 2.0, retries: int = 3) -> float:
    """PARAM_SET ``name`` and wait for the autopilot's PARAM_VALUE echo; returns the stored value.

    Raises
    ------
    LinkLost
        No PARAM_VALUE for ``name`` after ``retries`` resends.
    VehicleError
        The echoed value differs from ``value`` (the autopilot refused or does not know it).
    """
    for _ in range(retries + 1):
        with link.expect("PARAM_VALUE", condition=lambda m: str(m.param_id) == name) as pending:
            link.send(mavlink.MAVLink_param_set_message(target_system, target_component, name.encode("ascii"),
                                                        float(value), mavlink.MAV_PARAM_TYPE_REAL32))
        try:
            echoed = float(pending.result(timeout_s=timeout_s).msg.param_value)
        except TimeoutError:
            continue
        if not math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6):
            raise VehicleError(f"{name} is {echoed:g} after setting it to {value:g}")
        return echoed
    raise LinkLost(f"no PARAM_VALUE for {name} after {retries + 1} tries")


def read_parameter(link: Any, name: str, *, target_system: int = 1, target_component: int = 1,
                   timeout_s: float = 2.0, retries: int = 3) -> float | None:
    """PARAM_REQUEST_READ ``name``; its value, or None when the autopilot does not answer."""
    for _ in range(retries + 1):
        with link.expect("PARAM_VALUE", condition=lambda m: str(m.param_id) == name) as pending:
            link.send(mavlink.MAVLink_param_request_read_message(target_system, target_component,
                                                                 name.encode("ascii"), -1))
        try:
            return float(pending.result(timeout_s=timeout_s).msg.param_value)
        except TimeoutError:
            continue
    return None


def parameter_differences(link: Any, wanted: dict[str, float], *, target_system: int = 1,
                          target_component: int = 1, timeout_s: float = 1.0) -> dict[str, tuple[float, float | None]]:
    """Parameters whose value on the autopilot is not ``wanted`` (name -> (wanted, actual or None)).

    The autopilot stores REAL32: values are compared at float32 precision. ``None``: the
    autopilot did not answer for that name (no such parameter: e.g. the player is not running).
    """
    out: dict[str, tuple[float, float | None]] = {}
    for name, value in wanted.items():
        actual = read_parameter(link, name, target_system=target_system, target_component=target_component,
                                timeout_s=timeout_s, retries=2)
        if actual is None or not math.isclose(actual, value, rel_tol=1e-6, abs_tol=1e-5):
            out[name] = (value, actual)
    return out


def configure_player(link: Any, wanted: dict[str, float], *, target_system: int = 1, target_component: int = 1,
                     log: Callable[[str], None] = lambda _: None) -> dict[str, float]:
    """Set the player's ``HPG_`` parameters (an aircraft profile's) and read each one back.

    Raises
    ------
    LinkLost, VehicleError
        As :func:`set_parameter` (e.g. the player is not running, so its parameters do not exist).
    """
    done = {}
    for name, value in wanted.items():
        done[name] = set_parameter(link, name, value, target_system=target_system, target_component=target_component)
        log(f"{name} = {value:g}")
    return done


def install_player(connect: Callable[[], Any], *, loop_rate_hz: int | None = 200,
                   heap_bytes: int | None = None, target_system: int = 1, target_component: int = 1,
                   ready_timeout_s: float = 60.0, log: Callable[[str], None] = lambda _: None) -> InstallReport:
    """Upload the player, enable scripting, reboot and confirm the script came up.

    Parameters
    ----------
    connect : callable
        ``connect() -> MessageLink`` opening the vehicle link (called again after the reboot;
        it should wait for the vehicle's HEARTBEAT).
    loop_rate_hz : int or None
        ``SCHED_LOOP_RATE`` to set: a multiple of the player's table rate ``HPG_LOOP_HZ`` (100 Hz);
        200 puts every table sample on the servos within half a sample period. None leaves it.
    heap_bytes : int or None
        ``SCR_HEAP_SIZE``; None raises it to :data:`MIN_HEAP_BYTES` only when it is smaller.
    ready_timeout_s : float
        Wait this long after the reboot for the script's announcement, s.

    Raises
    ------
    VehicleError
        An upload whose CRC32 the autopilot does not confirm, a parameter that did not stick, or
        no announcement of the expected version (e.g. a Lua error: its STATUSTEXT is quoted).
    LinkLost
        The autopilot stopped answering.
    """
    from onboard.ardupilot import TABLE_DIRECTORY, player_version, script_files
    from protocol.ftp import ftp_crc32
    from telemetry.ftp import FtpClient, FtpError, FtpTimeout

    report = InstallReport(version=player_version())
    link = connect()
    try:
        t0 = time.monotonic()
        try:
            with FtpClient(link, target_system=target_system, target_component=target_component, timeout_s=1.5) as ftp:
                for directory in (*_SCRIPT_DIRECTORIES, TABLE_DIRECTORY):
                    try:
                        ftp.mkdir(directory)
                    except FtpError as exc:
                        if "FileExists" not in str(exc) and "FILE_EXISTS" not in str(exc):
                            raise
                for item in script_files():
                    data = item.read_bytes()
                    ftp.upload(item.remote, data)
                    remote_crc = ftp.crc32(item.remote)
                    if remote_crc != ftp_crc32(data):
                        raise VehicleError(f"{item.remote}: the autopilot's CRC32 0x{remote_crc:08x} is not that of "
                                           f"the {len(data)} bytes sent (0x{ftp_crc32(data):08x})")
                    report.files.append((item.remote, len(data), remote_crc))
                    log(f"uploaded {item.remote} ({len(data)} bytes, CRC32 0x{remote_crc:08x} confirmed)")
        except FtpTimeout as exc:
            raise LinkLost(f"FTP upload timed out: {exc}") from exc
        except FtpError as exc:
            raise VehicleError(f"FTP upload failed: {exc}") from exc
        report.upload_s = time.monotonic() - t0
        wanted: dict[str, float] = {"SCR_ENABLE": 1.0}
        if loop_rate_hz:
            wanted["SCHED_LOOP_RATE"] = float(loop_rate_hz)
        heap_now = read_parameter(link, "SCR_HEAP_SIZE", target_system=target_system, target_component=target_component)
        if heap_bytes is not None:
            wanted["SCR_HEAP_SIZE"] = float(heap_bytes)
        elif heap_now is None or heap_now < MIN_HEAP_BYTES:
            wanted["SCR_HEAP_SIZE"] = float(MIN_HEAP_BYTES)
        for name, value in wanted.items():
            report.parameters[name] = set_parameter(link, name, value, target_system=target_system,
                                                    target_component=target_component)
            log(f"{name} = {value:g}")
        link.send(mavlink.MAVLink_command_long_message(target_system, target_component,
                                                       mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                                       1, 0, 0, 0, 0, 0, 0))
        log("rebooting the autopilot")
        time.sleep(0.3)  # let the command leave before the link goes down
    finally:
        link.close()
    t_reboot = time.monotonic()
    link = _reconnect(connect, deadline=t_reboot + ready_timeout_s)
    try:
        report.announcement = _wait_ready(link, report.version, target_system,
                                          deadline=t_reboot + ready_timeout_s)
    finally:
        link.close()
    report.reboot_to_ready_s = time.monotonic() - t_reboot
    log(report.announcement)
    return report


def _reconnect(connect: Callable[[], Any], *, deadline: float) -> Any:
    time.sleep(0.5)  # the SITL re-executes in place; a real board needs seconds
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            return connect()
        except (OSError, TimeoutError, LookupError) as exc:
            last = exc
            time.sleep(0.3)
    raise LinkLost(f"autopilot not back after the reboot: {last}")


def _wait_ready(link: Any, version: str, target_system: int, *, deadline: float) -> str:
    wanted_int = version_int(version)
    found = threading.Event()
    result: dict[str, str] = {}
    errors: list[str] = []

    def on_message(received: Any) -> None:
        msg = received.msg
        if msg.get_srcSystem() != target_system:
            return
        if msg.get_type() == "STATUSTEXT":
            text = str(msg.text)
            if text.startswith("HPG: player "):
                result["text"] = text
                if f"player {version} " in text + " ":
                    found.set()
            elif text.startswith("Lua:") or "hapgs_player" in text:
                errors.append(text)
        elif msg.get_type() == "NAMED_VALUE_INT" and str(msg.name) == "PLY_VER":
            if int(msg.value) == wanted_int:
                result.setdefault("text", f"player {version} announced (PLY_VER {msg.value})")
                found.set()
            else:
                result["other"] = f"PLY_VER {msg.value}, expected {wanted_int}"

    unsubscribe = link.subscribe(on_message, types=("STATUSTEXT", "NAMED_VALUE_INT"))
    try:
        if not found.wait(max(0.0, deadline - time.monotonic())):
            detail = "; ".join(errors[-3:]) or result.get("other") or result.get("text", "nothing from the script")
            raise VehicleError(f"the player did not announce version {version} after the reboot: {detail}")
    finally:
        unsubscribe()
    return result["text"]
