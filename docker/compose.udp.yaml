# Override: a real autopilot (or a MAVLink router such as mavlink-router or MAVProxy on the
# host) that sends MAVLink over UDP to port 14550 of the ground laptop.
#
#     docker compose -f docker/compose.yaml -f docker/compose.udp.yaml up service
#
# The port is published to 127.0.0.1 by default (a router on the laptop forwards to it).
# To take the autopilot's packets straight off the radio network set HAPGS_MAVLINK_BIND to
# the laptop's address on that network, e.g. HAPGS_MAVLINK_BIND=192.168.1.10.

services:
  service:
    ports:
      - "${HAPGS_MAVLINK_BIND:-127.0.0.1}:14550:14550/udp"
