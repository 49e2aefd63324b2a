"""``hapgs stream`` (the RC-override fallback) on the real ArduPlane SITL, with the arduplane-sitl profile.

RC_CHANNELS_OVERRIDE reaches the surfaces as such only in MANUAL (in FBWA/CRUISE the stick is a
demand to the attitude controllers), so the profile streams in MANUAL; the test plays the safety
pilot: it switches to MANUAL, holds the throttle (RC3) itself, and takes CRUISE back afterwards.
ArduPilot takes RC override only from SYSID_MYGCS (255 by default) and hapgs sends as 245: the
stream refuses to start until they agree, then flies with SYSID_MYGCS = 245.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading

import numpy as np
import pytest

from groundstation.aircraft import load_profile
from groundstation.cli.vehicle import load_approved_table
from groundstation.vehicle.streaming import StreamMap, plan_stream
from protocol.mavlink import GCS_SYSTEM_ID, PILOT_GCS_SYSTEM_ID, mavlink

from .arduplane import MODE_CRUISE, REPO

MODE_MANUAL = 0
PROFILE = load_profile("arduplane-sitl")


def _hapgs(*argv: str, timeout_s: float = 90.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *argv], capture_output=True, text=True,
                          timeout=timeout_s, cwd=REPO, env=env)


class _Throttle:
    """The safety pilot's throttle: RC3 override at ~3 Hz (RC_OVERRIDE_TIME is 3 s)."""

    def __init__(self, plane, pwm: int = 1550) -> None:
        self.plane, self.pwm = plane, pwm
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _message(self, value: int):
        channels = [65535] * 18
        channels[2] = value
        return mavlink.MAVLink_rc_channels_override_message(1, 1, *channels)

    def _run(self) -> None:
        while not self.stop.is_set():
            self.plane.link.send(self._message(self.pwm))
            self.stop.wait(0.3)

    def release(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        for _ in range(3):
            self.plane.link.send(self._message(0))


@pytest.fixture
def stream_ready(airborne):
    """SYSID_MYGCS = hapgs's id, the pilot's throttle held, in MANUAL; CRUISE and 255 again afterwards."""
    plane = airborne
    plane.set_param("SYSID_MYGCS", GCS_SYSTEM_ID)
    throttle = _Throttle(plane)
    try:
        plane.set_mode(MODE_MANUAL)
        yield plane
    finally:
        plane.set_mode(MODE_CRUISE)
        throttle.release()
        plane.set_param("SYSID_MYGCS", PILOT_GCS_SYSTEM_ID)
        plane.wait_steady(timeout_s=120)


def test_stream_refused_while_the_autopilot_would_ignore_the_override(airborne, ardupilot_sitl):
    assert airborne.get_param("SYSID_MYGCS") == PILOT_GCS_SYSTEM_ID
    run = _hapgs("stream", "stab-doublet-up", "--mavlink", ardupilot_sitl.serial2_connection,
                 "--aircraft", "arduplane-sitl")
    assert run.returncode == 1, run.stdout + run.stderr
    assert ("the autopilot takes RC override only from SYSID_MYGCS = 255, and hapgs sends as system 245"
            in run.stderr) and "nothing streamed" in run.stderr


def test_stream_flies_on_arduplane_and_the_servos_follow_the_profiles_mapping(stream_ready, ardupilot_sitl):
    plane = stream_ready
    manoeuvre = "stab-doublet-up"
    plan = plan_stream(load_approved_table(manoeuvre, aircraft=PROFILE), StreamMap.from_dict(PROFILE.stream_map()))
    with plane.lock:
        plane.servo.clear()
    run = _hapgs("stream", manoeuvre, "--mavlink", ardupilot_sitl.serial2_connection, "--aircraft", "arduplane-sitl")
    out = run.stdout
    print("\n" + out + run.stderr)
    assert run.returncode == 0, out + run.stderr
    assert "check mode: ok (vehicle in MANUAL)" in out and "SYSID_MYGCS = 245: the autopilot takes our RC override" in out
    # a row the sender wakes up for more than a period late is skipped and counted, not sent stale
    # (groundstation.vehicle.streaming): on a loaded machine (load 11 on 2 cores: 76 of 85 seen) some are
    sent = re.search(rf"stream completed; (\d+)/{plan.n_samples} rows", out)
    assert sent is not None and int(sent.group(1)) >= 0.75 * plan.n_samples, out
    echo = re.search(r"servo echo: (\d+)/(\d+) held steps seen in SERVO_OUTPUT_RAW, RC_CHANNELS_OVERRIDE sent -> "
                     r"servo output received p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms", out)
    assert echo is not None, out
    matched, steps = int(echo.group(1)), int(echo.group(2))
    # the doublet's two plateaus (first up, then down) reach the elevator
    assert steps >= 2 and matched == steps
    assert 0.0 < float(echo.group(3)) <= float(echo.group(5)) < 500.0  # an echo, not a coincidence
    # on the servo side, everything the elevator showed was trim or a table row through the profile's
    # mapping: RC (1500 - 31.25 us/deg) -> SERVO2 (1500 - 25 us/deg), within integer rounding
    stab = PROFILE.output("stabiliser")
    column = [o.surface for o in plan.stream_map.outputs].index("stabiliser")
    deflection = (plan.outputs[:, column] - 1500.0) / -31.25
    expected = np.unique(np.round(stab.pwm(deflection)))
    with plane.lock:
        seen = [int(m.servo2_raw) for m in plane.servo]
    moved = [v for v in seen if abs(v - stab.pwm_trim) > 2]
    assert len(moved) >= 20, seen  # 0.8 s of doublet at 100 Hz
    assert all(np.min(np.abs(expected - v)) <= 2 for v in moved), sorted(set(moved))
    assert min(moved) <= stab.pwm(1.0) + 2 and max(moved) >= stab.pwm(-1.0) - 2  # both plateaus, 1 deg each
