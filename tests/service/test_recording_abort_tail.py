"""A recording closed right after an abort still holds the vehicle's answer to it.

The service marks a run aborted the moment the abort is sent, so a director (or a script) may
close the flight before the vehicle's PLY_STATE ABORTED has arrived. The safety core then
finishes the file only once that answer is recorded, or after ``abort_timeout_s`` + 1 s, and
says so in the recording. Here the vehicle is a scripted MAVLink peer on real UDP, so the test
decides when the answer leaves: only after the recording has been asked to stop.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import pytest
from pymavlink import mavutil

from groundstation.safety import SafetyConfig
from groundstation.safety.core import SafetyCore
from protocol.mavlink import mavlink
from protocol.player import Command, PlayerState
from telemetry.link import open_link
from telemetry.recording.reading import Recording

VEHICLE = (7, 1)


class ScriptedVehicle:
    """A vehicle that acks every COMMAND_LONG and reports the player's state only when told."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=VEHICLE[0],
                                               source_component=VEHICLE[1], dialect="ardupilotmega")
        self.commands: list[int] = []
        self.abort_seen = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="scripted-vehicle", daemon=True)
        self._thread.start()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                     mavlink.MAV_STATE_ACTIVE)

    def player(self, state: PlayerState, abort_code: int = 0) -> None:
        """One player report: PLY_STATE, then its PLY_ABRT (as the vehicle sends them)."""
        self.conn.mav.named_value_int_send(0, b"PLY_STATE", int(state))
        self.conn.mav.named_value_int_send(0, b"PLY_ABRT", abort_code)

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if msg is None:
                continue
            self.commands.append(int(msg.command))
            self.conn.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED)
            if int(msg.command) == int(Command.ABORT):
                self.abort_seen.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()


class Emitted:
    """The core's emitted records, waitable."""

    def __init__(self) -> None:
        self.records: list[tuple] = []
        self._cond = threading.Condition()

    def __call__(self, record: tuple) -> None:
        with self._cond:
            self.records.append(record)
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float = 30.0) -> tuple:
        with self._cond:
            found = self._cond.wait_for(lambda: next((r for r in self.records if predicate(r)), None), timeout_s)
        assert found, f"not emitted within {timeout_s} s; got {[r[0] for r in self.records]}"
        return found


class LogSeen(logging.Handler):
    """Sets ``seen`` when the safety core logs a line containing ``needle`` (on any thread)."""

    def __init__(self, needle: str) -> None:
        super().__init__(logging.INFO)
        self.needle = needle
        self.seen = threading.Event()
        self._logger = logging.getLogger("groundstation.safety.core")

    def emit(self, record: logging.LogRecord) -> None:
        if self.needle in record.getMessage():
            self.seen.set()

    def __enter__(self) -> LogSeen:
        self._level = self._logger.level
        self._logger.setLevel(logging.INFO)
        self._logger.addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        self._logger.removeHandler(self)
        self._logger.setLevel(self._level)


@pytest.fixture
def running(tmp_path):
    """A safety core recording into ``flight.mcap`` with the scripted vehicle's player RUNNING."""
    emitted = Emitted()
    link = open_link("udpin:127.0.0.1:0")
    core = SafetyCore(SafetyConfig(connection="unused", read_channel_map=False, abort_timeout_s=0.5),
                      emitted, link=link)
    vehicle = ScriptedVehicle(link.local_address[1])
    path = tmp_path / "flight.mcap"
    try:
        vehicle.heartbeat()
        emitted.wait_for(lambda r: r[0] == "pinned")
        core.start_recording(str(path), {"flight_id": "1"})
        vehicle.player(PlayerState.RUNNING)
        emitted.wait_for(lambda r: r[:2] == ("player", "RUNNING"))
        yield core, vehicle, emitted, path
    finally:
        vehicle.close()
        core.close()


def _events(path: Path) -> list:
    with Recording(path) as recording:
        return list(recording.events())


def test_the_vehicles_abort_answer_after_the_stop_request_is_still_recorded(running):
    core, vehicle, emitted, path = running
    with LogSeen("waiting up to") as waiting:
        core.abort(1, "dana")
        assert vehicle.abort_seen.wait(30)
        emitted.wait_for(lambda r: r[0] == "abort_done")
        stats: dict = {}
        stopper = threading.Thread(target=lambda: stats.update(core.stop_recording()), daemon=True)
        stopper.start()
        assert waiting.seen.wait(30), "stop_recording did not wait for the vehicle's answer to the abort"
        vehicle.player(PlayerState.ABORTED, abort_code=20)  # the answer leaves only now
        stopper.join(30)
        assert not stopper.is_alive()
    assert stats["error"] is None and stats["events"] >= 2, stats
    events = _events(path)
    aborts = [e for e in events if e.name == "manoeuvre.abort"]
    assert [e.message for e in aborts] == ["abort command", "ABORTED"], events
    assert aborts[1].fields["abort_code"] == 20 and aborts[0].fields["acked"] is True
    assert not [e for e in events if e.name == "recording.abort_unconfirmed"]


def test_a_vehicle_that_never_answers_the_abort_delays_the_close_only_boundedly(running):
    core, vehicle, emitted, path = running
    core.abort(1, "dana")
    emitted.wait_for(lambda r: r[0] == "abort_done")
    stats = core.stop_recording()  # no PLY_STATE ABORTED ever comes: returns after 0.5 + 1 s
    assert stats["error"] is None
    events = _events(path)
    unconfirmed = [e for e in events if e.name == "recording.abort_unconfirmed"]
    assert len(unconfirmed) == 1 and unconfirmed[0].fields["player_state"] == "RUNNING", events
    assert unconfirmed[0].fields["waited_s"] >= 1.5
    assert [e.message for e in events if e.name == "manoeuvre.abort"] == ["abort command"]


def test_a_recording_with_no_abort_outstanding_closes_without_waiting(running):
    core, vehicle, emitted, path = running
    vehicle.player(PlayerState.COMPLETED)
    emitted.wait_for(lambda r: r[:2] == ("player", "COMPLETED"))
    with LogSeen("waiting up to") as waiting:
        core.stop_recording()
    assert not waiting.seen.is_set()
    names = [e.name for e in _events(path)]
    assert "manoeuvre.end" in names and "recording.abort_unconfirmed" not in names, names
