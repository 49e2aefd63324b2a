# hapgs on a ground laptop: the ground-station service and a separate SITL aircraft.
#
#     docker compose -f docker/compose.yaml up --build
#
# Then open http://127.0.0.1:8000/ (the console). Only the API port is published, and only
# to 127.0.0.1 on the host. MAVLink (UDP 14550) stays inside the service's network namespace,
# which the SITL container shares.
# For a real autopilot instead of the SITL see docker/README.md (compose.serial.yaml,
# compose.udp.yaml).

name: hapgs

x-hapgs-image: &hapgs-image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: hapgs:0.1.0
  user: "10001:10001"
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  restart: unless-stopped
  environment:
    MAVLINK20: "1"

services:
  service:
    <<: *hapgs-image
    command:
      - hapgs
      - serve
      - --mavlink
      - udpin:0.0.0.0:14550
      - --data
      - /data
      - --host
      - 0.0.0.0
      - --port
      - "8000"
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - hapgs-data:/data
    healthcheck:
      test: ["CMD", "python", "/app/docker/healthcheck.py", "api", "http://127.0.0.1:8000/api/v1/health"]
      interval: 10s
      timeout: 4s
      start_period: 40s
      retries: 3

  sitl:
    <<: *hapgs-image
    # A separate container that shares the service's network namespace (a sidecar): the SITL
    # talks MAVLink only to loopback, as it does everywhere else, and nothing of it is
    # reachable from outside. It sends to the service's UDP 14550 and gets the commands back
    # on the same socket.
    network_mode: "service:service"
    command:
      - hapgs
      - sitl
      - --mavlink
      - udpout:127.0.0.1:14550
    depends_on:
      service:
        condition: service_started
    healthcheck:
      # The SITL sends ~800 MAVLink datagrams/s, the service a few: 100 in 1 s means the SITL runs.
      test: ["CMD", "python", "/app/docker/healthcheck.py", "udp-out", "--window-s", "1", "--min-datagrams", "100"]
      interval: 10s
      timeout: 4s
      start_period: 20s
      retries: 3

volumes:
  # SQLite state, tokens, audit log and MCAP recordings; survives `docker compose down`.
  hapgs-data:
