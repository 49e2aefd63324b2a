"""The one place where hapgs chooses its MAVLink dialect.

pymavlink picks MAVLink 1 or 2 from the ``MAVLINK20`` environment variable at import time,
and ``mavutil`` rewrites ``MAVLINK_DIALECT`` as a side effect. Every hapgs module imports
the dialect from here, so the choice (MAVLink 2, ``common.xml``) is made once and explicitly.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "common")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink", "new_codec", "GCS_SYSTEM_ID", "GCS_COMPONENT_ID", "VEHICLE_SYSTEM_ID", "VEHICLE_COMPONENT_ID",
           "PILOT_GCS_SYSTEM_ID", "PILOT_GCS_COMPONENT_ID"]

#: hapgs's own MAVLink system id by default. Not 255: QGroundControl and Mission Planner send as
#: 255/190 by default, and a test team keeps one of them running beside hapgs on the same vehicle
#: (sometimes through hapgs's ``--forward``). Two ground stations with one id would each get the
#: other's COMMAND_ACKs and FTP replies, and the onboard player's GCS-heartbeat watch (by system
#: id) would take the pilot's heartbeat for hapgs's. The price: ArduPilot takes RC overrides and
#: runs its GCS failsafe only for ``SYSID_MYGCS`` (255 by default), see docs/ardupilot.md.
GCS_SYSTEM_ID = 245
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
#: The ids QGroundControl and Mission Planner use by default (and ArduPilot's default SYSID_MYGCS).
PILOT_GCS_SYSTEM_ID = 255
PILOT_GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
VEHICLE_SYSTEM_ID = 1
VEHICLE_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1


def new_codec(source_system: int, source_component: int) -> "mavlink.MAVLink":
    """Return a MAVLink 2 encoder/decoder that writes to no file (``pack`` and ``parse_buffer`` only).

    Parameters
    ----------
    source_system, source_component : int
        MAVLink ids stamped on packed messages.
    """
    codec = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
    codec.robust_parsing = True
    return codec
