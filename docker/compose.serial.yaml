# Override: a real autopilot on a serial port (USB telemetry radio or direct USB).
#
#     HAPGS_SERIAL=/dev/ttyUSB0 docker compose -f docker/compose.yaml -f docker/compose.serial.yaml up service
#
# Start only `service`: the SITL is not wanted when a real aircraft is connected.

services:
  service:
    devices:
      - "${HAPGS_SERIAL:-/dev/ttyUSB0}:/dev/autopilot"
    # The image's user is in dialout; add the device's group id on hosts where it differs.
    group_add:
      - dialout
    command:
      - hapgs
      - serve
      - --mavlink
      - "/dev/autopilot,${HAPGS_BAUD:-57600}"
      - --data
      - /data
      - --host
      - 0.0.0.0
      - --port
      - "8000"
