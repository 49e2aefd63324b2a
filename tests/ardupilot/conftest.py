"""One real ArduPlane SITL for all the ArduPilot tests (see arduplane.py), stopped after the last of them.

Sharing is sound here because every test sets the player parameters it relies on and leaves
the aircraft in steady CRUISE (a flight test that disturbs it waits for it to settle again), and
starting, installing and taking off cost ~30 s that would otherwise be paid per test.

Speed: the SITL boots and takes off at SPEEDUP 5 (sim time), then flies the manoeuvres at
SIM_SPEEDUP 1: ArduPilot's SITL wakes a Lua script no more often than every ~5.8 ms of *wall*
time, so at SPEEDUP 5 the script would run only every ~29 ms of sim time, slower than the
100 Hz table (measured; docs/ardupilot.md).
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from groundstation.cli import main as hapgs_main
from groundstation.vehicle import VehicleClient

from .arduplane import Plane, bundle_missing_reason, start_sitl

BOOT_SPEEDUP = 5
#: Player parameters for the SITL's ``plane`` model (cruise 22 m/s; profiles come in issue 13 item 2).
PLAYER_PARAMS = {
    "HPG_VS": 12.0, "HPG_VNE": 35.0, "HPG_OUT_MARG": 1.0, "HPG_GCS_TMO": 3.0, "HPG_BANK_LIM": 45.0,
    "HPG_STAB_USD": -100.0, "HPG_AIL_USD": -100.0, "HPG_RUD_USD": -100.0, "HPG_REL_MS": 0.0,
    "HPG_RCV_MODE": -1.0, "HPG_FREE_S": 0.0, "HPG_TBL_MAXB": 262144.0, "HPG_LIM_STAB": 15.0,
    "HPG_LIM_AIL": 15.0, "HPG_LIM_RUD": 15.0, "HPG_RATE_LIM": 30.0,
}


#: Test files whose own ground station (a hapgs serve / demo) uses ArduPilot's MAVLink FTP on
#: SERIAL2 and then leaves. After that, FTP requests on SERIAL1 (the session's test link) went
#: unanswered for the rest of the session (seen three times: demo, then every upload of
#: test_ardupilot_flight/verify timed out on CREATE_FILE, while parameters and telemetry still
#: flowed; a later SERIAL2 client got NAK FAIL as if a file were left open), whereas a second
#: SERIAL2 client right after worked. So these run after every other ArduPilot test.
SERIAL2_FTP_LAST = ("test_ardupilot_demo.py", "test_ardupilot_service.py", "test_ardupilot_service_envelope.py")


def pytest_collection_modifyitems(config, items):
    """Move the SERIAL2-FTP files behind the other ArduPilot tests (stable otherwise)."""
    here = Path(__file__).parent
    ours = [i for i in items if Path(str(i.fspath)).parent == here]
    if not ours:
        return
    last = [i for i in ours if Path(str(i.fspath)).name in SERIAL2_FTP_LAST]
    if not last:
        return
    moved = set(map(id, last))
    rest = [i for i in items if id(i) not in moved]
    others = [k for k, i in enumerate(rest) if i in ours]
    at = others[-1] + 1 if others else len(rest)
    items[:] = rest[:at] + last + rest[at:]


@dataclass
class InstallOutcome:
    exit_code: int
    output: str
    duration_s: float


@pytest.fixture(scope="package")
def ardupilot_sitl():
    reason = bundle_missing_reason()
    if reason:
        pytest.skip(reason)
    sitl = start_sitl(speedup=BOOT_SPEEDUP)
    try:
        yield sitl
    finally:
        sitl.stop()


@pytest.fixture(scope="package")
def installed(ardupilot_sitl) -> InstallOutcome:
    """``hapgs ardupilot install --mavlink tcp:127.0.0.1:<SERIAL1>`` through the CLI entry point."""
    out = io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = hapgs_main(["ardupilot", "install", "--mavlink", ardupilot_sitl.connection])
    return InstallOutcome(code, out.getvalue(), time.monotonic() - t0)


@pytest.fixture(scope="package")
def plane(ardupilot_sitl, installed):
    if installed.exit_code != 0:
        pytest.fail(f"install failed ({installed.exit_code}):\n{installed.output}\n{ardupilot_sitl.log_tail()}")
    p = Plane(ardupilot_sitl)
    p.streams(servo_hz=100)  # half the 200 Hz loop: the most ArduPilot streams
    p.set_param("TKOFF_ALT", 100)
    p.set_param("FLIGHT_OPTIONS", 8)
    yield p
    p.close()


@pytest.fixture
def player(plane):
    """The aircraft with the player's test parameters set afresh."""
    for name, value in PLAYER_PARAMS.items():
        plane.set_param(name, value)
    return plane


@pytest.fixture(scope="package")
def client(plane):
    with VehicleClient(plane.link, command_timeout_s=1.0, command_retries=3) as c:
        yield c


@pytest.fixture(scope="package")
def airborne(plane):
    """In steady CRUISE at ~100 m, then at SIM_SPEEDUP 1 for faithful Lua timing."""
    plane.take_off_to_cruise()
    plane.set_param("SIM_SPEEDUP", 1)
    plane.link.stop_heartbeat()
    plane.link.start_heartbeat(rate_hz=2.0)
    plane.wait_steady()
    return plane
