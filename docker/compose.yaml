# A Zenoh router (the official zenohd), the ground server and three simulated X-wings, every xwing process a
# Zenoh client of the router. docs/deployment.md explains it; in short, from the repository root:
#
#   docker/make-secrets.sh                          # identities for the router's access control, once
#   sudo chown -R 10001:10001 docker/secrets/gcs docker/secrets/x? docker/secrets/viewer  # the images' user
#   docker compose -p xwing -f docker/compose.yaml up --build
#   docker compose -p xwing -f docker/compose.yaml logs gcs | grep console   # the console URL with the operator token
#
# Settings (environment or a .env file beside this file), with their defaults:
#   XWING_ZENOH_ROUTER   tcp/zenohd:7447   the router endpoint every xwing process connects to
#   XWING_ZENOH_AUTH     usrpwd            which identity file the processes load: usrpwd or tls
#   XWING_ZENOHD_CONFIG  zenohd.json5      the router's config (zenohd-tls.json5 for mutual TLS; then also
#                                          XWING_ZENOH_AUTH=tls and XWING_ZENOH_ROUTER=tls/zenohd:7447)
#   XWING_ZENOHD_IMAGE   eclipse/zenoh:1.10.2   keep it on the Zenoh version of the Python package
#   XWING_SECRETS        ./secrets         what docker/make-secrets.sh wrote
#   XWING_ZENOH_BIND     127.0.0.1         host address the router is published on (0.0.0.0: real vehicles on
#   XWING_ZENOH_PORT     7447              the network can connect; open it only with ACL and TLS on)
#   XWING_GCS_BIND       127.0.0.1         host address and port of the console
#   XWING_GCS_PORT       8000
#   XWING_GCS_ORIGIN     http://localhost:8000   the browser origin the console is opened from
#   XWING_GCS_VIEW_PORT  8001              the 3D view's own port (its own origin: docs/console.md), published
#                                          on XWING_GCS_BIND under the same number (the page asks for it)
#   XWING_TOKEN, XWING_VIEWER_TOKEN        the gcs's tokens (default: generated in its volume, printed at start)
#   XWING_TAG            latest            tag of the xwing images built here
#
# One vehicle is two services, sim (plant + flight-controller emulator, listens for MAVLink on UDP 14550)
# and flight (sends to <vehicle>-sim:14550), both under the vehicle's identity. To add x4: copy the x3 pair,
# replace x3 by x4 (and the seed), and add x4 to make-secrets.sh's identities and to the router's rules
# (docker/zenohd.json5 and docker/zenohd-tls.json5).

x-zenoh-router: &router ${XWING_ZENOH_ROUTER:-tcp/zenohd:7447}
x-zenoh-config: &zenoh-config /etc/xwing/zenoh/${XWING_ZENOH_AUTH:-usrpwd}.json5
x-geofence: &geofence --geofence=-10,-10,-1,10,10,8
# Keys written by make-secrets.sh into each identity's folder: the bus key (only its holders command a vehicle)
# and, per vehicle, the MAVLink 2 signing key of its FC link (docs/security.md).
x-bus-key: &bus-key --bus-key-file=/etc/xwing/zenoh/bus.key
x-mavlink-key: &mavlink-key --signing-key-file=/etc/xwing/zenoh/mavlink.key

x-xwing: &xwing
  restart: unless-stopped
  depends_on: [zenohd]
  read_only: true
  tmpfs: [/tmp]
  security_opt: ["no-new-privileges:true"]
  cap_drop: [ALL]

x-sim: &sim
  <<: *xwing
  ulimits: { nice: 30 }  # RLIMIT_NICE 30 lets the non-root user run at nice -10: --priority high
  image: xwing-sim:${XWING_TAG:-latest}
  build: { context: .., dockerfile: docker/sim.Dockerfile }

x-flight: &flight
  <<: *xwing
  ulimits: { nice: 30 }  # RLIMIT_NICE 30 lets the non-root user run at nice -10: --priority high
  image: xwing-flight:${XWING_TAG:-latest}
  build: { context: .., dockerfile: docker/flight.Dockerfile }

services:
  zenohd:
    image: ${XWING_ZENOHD_IMAGE:-eclipse/zenoh:1.10.2}
    restart: unless-stopped
    init: true
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    ports:
      - "${XWING_ZENOH_BIND:-127.0.0.1}:${XWING_ZENOH_PORT:-7447}:7447/tcp"
    volumes:
      - ./${XWING_ZENOHD_CONFIG:-zenohd.json5}:/etc/zenoh/zenohd.json5:ro
      - ${XWING_SECRETS:-./secrets}/zenohd:/etc/zenoh/secrets:ro

  gcs:
    <<: *xwing
    image: xwing-gcs:${XWING_TAG:-latest}
    build: { context: .., dockerfile: docker/gcs.Dockerfile }
    command: [gcs, --host, 0.0.0.0, --port, "8000", --view-port, "${XWING_GCS_VIEW_PORT:-8001}", --no-browser,
              --origin, "${XWING_GCS_ORIGIN:-http://localhost:8000}",
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key]
    environment:
      XWING_TOKEN: ${XWING_TOKEN:-}
      XWING_VIEWER_TOKEN: ${XWING_VIEWER_TOKEN:-}
    ports:
      - "${XWING_GCS_BIND:-127.0.0.1}:${XWING_GCS_PORT:-8000}:8000/tcp"
      - "${XWING_GCS_BIND:-127.0.0.1}:${XWING_GCS_VIEW_PORT:-8001}:${XWING_GCS_VIEW_PORT:-8001}/tcp"
    volumes:
      - gcs-home:/home/xwing/.xwing
      - ${XWING_SECRETS:-./secrets}/gcs:/etc/xwing/zenoh:ro

  x1-sim:
    <<: *sim
    command: [sim, --vehicle, x1, --seed, "1", --fc, "udp:0.0.0.0:14550",
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x1:/etc/xwing/zenoh:ro"]
  x1-flight:
    <<: *flight
    depends_on: [zenohd, x1-sim]
    command: [flight, --vehicle, x1, --fc, "udp:x1-sim:14550", *geofence, --log-dir, /home/xwing/.xwing/onboard,
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x1:/etc/xwing/zenoh:ro", "x1-onboard:/home/xwing/.xwing/onboard"]

  x2-sim:
    <<: *sim
    command: [sim, --vehicle, x2, --seed, "2", --fc, "udp:0.0.0.0:14550",
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x2:/etc/xwing/zenoh:ro"]
  x2-flight:
    <<: *flight
    depends_on: [zenohd, x2-sim]
    command: [flight, --vehicle, x2, --fc, "udp:x2-sim:14550", *geofence, --log-dir, /home/xwing/.xwing/onboard,
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x2:/etc/xwing/zenoh:ro", "x2-onboard:/home/xwing/.xwing/onboard"]

  x3-sim:
    <<: *sim
    command: [sim, --vehicle, x3, --seed, "3", --fc, "udp:0.0.0.0:14550",
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x3:/etc/xwing/zenoh:ro"]
  x3-flight:
    <<: *flight
    depends_on: [zenohd, x3-sim]
    command: [flight, --vehicle, x3, --fc, "udp:x3-sim:14550", *geofence, --log-dir, /home/xwing/.xwing/onboard,
              --zenoh-mode, client, --zenoh-connect, *router, --zenoh-config, *zenoh-config, *bus-key, *mavlink-key]
    volumes: ["${XWING_SECRETS:-./secrets}/x3:/etc/xwing/zenoh:ro", "x3-onboard:/home/xwing/.xwing/onboard"]

volumes:
  gcs-home:
  x1-onboard:
  x2-onboard:
  x3-onboard:
