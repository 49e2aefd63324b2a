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
