# eava in containers: the robot server and the control daemon, one image, two commands.
#
#   docker compose -f docker/compose.yaml up --build            # sim + daemon, peer to peer
#   EAVA_ENDPOINT=tcp/router:7447 \
#     docker compose -f docker/compose.yaml --profile router up  # the daemon through a router
#   EAVA_RERUN=connect:rerun+http://viewer:9876/proxy \
#     docker compose -f docker/compose.yaml --profile viewer up  # + Rerun web viewer
#
# Every knob is an environment variable with a default (see docker/README.md); the published
# ports bind 127.0.0.1 unless told otherwise (EAVA_ROUTER_BIND, for a router other hosts reach).
name: eava

x-eava: &eava
  image: eava:local
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  restart: "no"

services:
  # The MuJoCo robot server. Inside the compose network it must listen beyond loopback, so it
  # listens on all interfaces of its container (a non-loopback warning is expected here); the
  # port is not published on the host.
  sim:
    <<: *eava
    command:
      - sim
      - --scenario
      - ${EAVA_SCENARIO:-exp1}
      - --frontend
      - zenoh
      - --listen
      - tcp/0.0.0.0:7447
    expose:
      - "7447"
    healthcheck:
      # healthy once the Zenoh port accepts TCP connections (a bare connect, no Zenoh session)
      test:
        - CMD
        - python
        - -c
        - import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 60s

  # The control daemon. EAVA_ENDPOINT picks the path: tcp/sim:7447 (default, straight to the
  # robot server) or tcp/router:7447 (through the Zenoh router of the "router" profile, or any
  # router on another host).
  daemon:
    <<: *eava
    command:
      - daemon
      - --endpoint
      - zenoh://${EAVA_ENDPOINT:-tcp/sim:7447}
      - --controller
      - ${EAVA_CONTROLLER:-ca-eava}
      - --config
      - ${EAVA_SCENARIO:-exp1}
      - --rerun
      - ${EAVA_RERUN:-off}
      - --trace
      - runs/daemon-trace.npz
      - --summary
      - runs/daemon-summary.json
    volumes:
      - runs:/home/eava/runs
    depends_on:
      sim:
        condition: service_healthy
      router:
        condition: service_started
        required: false
      viewer:
        condition: service_started
        required: false

  # Optional Zenoh router (profile "router"): connects out to the robot server and listens for
  # daemons. Published on 127.0.0.1 by default; EAVA_ROUTER_BIND=0.0.0.0 lets other hosts in.
  router:
    image: eclipse/zenoh:1.10.2
    profiles: ["router"]
    command:
      - --config
      - /etc/zenoh/router.json5
      - --connect
      - ${EAVA_SIM_LOCATOR:-tcp/sim:7447}
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      - ${EAVA_ROUTER_BIND:-127.0.0.1}:7447:7447
    depends_on:
      sim:
        condition: service_healthy
    restart: "no"

  # Optional Rerun web viewer (profile "viewer"), from the same image: the viewer page on
  # http://127.0.0.1:9090 and the gRPC proxy the daemon streams to on 127.0.0.1:9876.
  viewer:
    <<: *eava
    profiles: ["viewer"]
    entrypoint: ["rerun"]
    command:
      - --serve-web
      - --bind
      - 0.0.0.0
      - --port
      - "9876"
      - --web-viewer-port
      - "9090"
    ports:
      - 127.0.0.1:9090:9090
      - 127.0.0.1:9876:9876

volumes:
  runs:
