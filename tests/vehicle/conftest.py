"""Fixtures: the SITL autopilot on UDP loopback and a ground-station link to it."""

from __future__ import annotations

import logging

import pytest


@pytest.fixture
def sitl():
    """The SITL vehicle in real time on ``udpin:127.0.0.1:<free port>``."""
    from sim_bridge.autopilot.runner import SitlVehicle
    from sim_bridge.model import FlexibleHapSim

    logging.getLogger("sim_bridge.autopilot.vehicle").setLevel(logging.ERROR)
    vehicle = SitlVehicle(FlexibleHapSim(seed=3), "udpin:127.0.0.1:0")
    vehicle.start()
    yield vehicle
    vehicle.close()


def connect(address):
    """A GCS link (1 Hz heartbeat) to ``address`` that has heard the vehicle."""
    from telemetry.link import open_link

    link = open_link(f"udpout:{address[0]}:{address[1]}", heartbeat=True)
    link.wait_for("HEARTBEAT", timeout_s=5.0, condition=lambda m: m.get_srcSystem() == 1)
    return link


@pytest.fixture
def gcs_link(sitl):
    link = connect(sitl.local_address)
    yield link
    link.close()


def wait_vehicle_time(link, seconds: float, *, timeout_s: float = 30.0) -> int:
    """Block until the vehicle's own clock has advanced ``seconds`` from now; return it (µs).

    The vehicle's HIGHRES_IMU ``time_usec`` is the clock: on a loaded machine the SITL may run
    slower than the wall clock, and what a test means by "two seconds of flight" is vehicle time.
    """
    first = link.wait_for("HIGHRES_IMU", timeout_s=timeout_s).msg.time_usec
    until = first + int(round(seconds * 1e6))
    return link.wait_for("HIGHRES_IMU", timeout_s=timeout_s, condition=lambda m: m.time_usec >= until).msg.time_usec


def wait_until(predicate, *, timeout_s: float, what: str) -> None:
    """Block until ``predicate()`` holds (checked every 10 ms); ``AssertionError`` naming ``what``."""
    import time

    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"{what} not within {timeout_s} s"
        time.sleep(0.01)
