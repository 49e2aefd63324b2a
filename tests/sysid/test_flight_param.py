"""sysid.flight sets HPG_FREE_S on the lockstep SITL before the card: the confirmation must count even
when it arrives before the ground station starts waiting (a real SITL, a real TCP link)."""

from __future__ import annotations

import threading

import pytest

from sim_bridge.autopilot import SitlVehicle
from sim_bridge.model import FlexibleHapSim
from sysid.flight import _set_free_response
from telemetry.link import open_link

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def sitl_link():
    vehicle = SitlVehicle(FlexibleHapSim(dt_s=0.01, seed=1), "tcpin:127.0.0.1:0", lockstep=True)
    vehicle.start()
    host, port = vehicle.local_address
    link = open_link(f"tcp:{host}:{port}")
    try:
        yield vehicle, link
    finally:
        link.close()
        vehicle.close()


def test_the_confirmation_counts_when_it_beats_the_wait(sitl_link):
    vehicle, link = sitl_link
    answers = threading.Semaphore(0)
    link.subscribe(lambda r: answers.release() if r.msg.param_id == "HPG_FREE_S" else None, types=("PARAM_VALUE",))
    real_send = link.send

    def sender_that_loses_the_cpu(msg):
        # what the CPU hog did: the vehicle's I/O thread answered and the link decoded the answer
        # to *this* send before the sending thread ran again (a fault timing alone cannot produce
        # on demand), on every attempt
        real_send(msg)
        assert answers.acquire(timeout=30.0), "the SITL did not answer PARAM_SET"

    link.send = sender_that_loses_the_cpu
    _set_free_response(link, vehicle, 6.5)  # raised "the autopilot did not confirm HPG_FREE_S" before
    assert vehicle.core.params["HPG_FREE_S"] == pytest.approx(6.5)
