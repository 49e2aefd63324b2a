"""Acceptance: MAVSDK 4.x (native binding, a MAVLink client we did not write) against `hapgs sitl`.

The vehicle sends to MAVSDK (`hapgs sitl --mavlink udpout:127.0.0.1:P`, MAVSDK `udpin://`), the
README's pairing for a ground station that listens.
"""

from __future__ import annotations

import time

import pytest

from acc_support import Background

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def _udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavsdk_discovers_the_sitl_reads_telemetry_and_params():
    port = _udp_port()
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert gcs.add_any_connection(f"udpin://127.0.0.1:{port}").name == "SUCCESS"
    sitl = Background(["sitl", "--mavlink", f"udpout:127.0.0.1:{port}"])
    try:
        system = gcs.first_autopilot(10.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        assert system.get_system_id() == 1 and system.has_autopilot()
        telemetry = Telemetry(system)
        deadline = time.monotonic() + 5
        while telemetry.attitude_euler().timestamp_us == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert abs(telemetry.attitude_euler().roll_deg) < 3
        param = Param(system)
        assert param.get_param_float("HPG_VS") == pytest.approx(6.5)
        assert param.get_param_float("HPG_VOMIN") == pytest.approx(9.1)
        assert param.get_param_float("HPG_VOMAX") == pytest.approx(11.0)
        assert param.get_param_float("HPG_VNE") == pytest.approx(14.5)
    finally:
        sitl.stop()
        gcs.destroy()
