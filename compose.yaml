# A zenohd router with its REST plugin, the planning service and the simulated arm, both in client
# mode behind the router. Everything else (your programs, `atp plan`, curl) talks to the router:
#
#   docker compose up --build
#   atp plan --mode client --connect tcp/localhost:7447 --goal 0,-0.7,0.2 --c 1 --z 0,1.2,0,0,0
#   curl 'http://localhost:8000/atp/plan?goal=0,-0.7,0.2;c=1;z=0,1.2,0,0,0'
#
# See docs/wire.md for the keys, the payloads and the REST reply format.

x-atp-image: &atp-image
  build:
    context: .
    dockerfile_inline: |
      FROM python:3.11-slim
      WORKDIR /atp
      # torch is pinned as `make venv` pins it. For a CPU-only image, point TORCH_INDEX at an index
      # that serves CPU wheels (build arg); left empty, pip takes the default index's build.
      ARG TORCH_INDEX=
      RUN pip install --no-cache-dir torch==2.13.0 ${TORCH_INDEX:+--index-url $TORCH_INDEX}
      COPY . /atp
      RUN pip install --no-cache-dir -e .
  image: atp:latest
  depends_on: [zenohd]
  restart: unless-stopped

services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--rest-http-port", "8000", "--no-multicast-scouting"]
    ports:
      - "7447:7447"     # zenoh
      - "8000:8000"     # REST plugin

  service:
    <<: *atp-image
    command: ["atp-service", "up", "--mode", "client", "--connect", "tcp/zenohd:7447",
              "--no-multicast-scouting", "--model-store", "/atp/model_store"]
    stop_signal: SIGTERM
    stop_grace_period: 15s

  sim:
    <<: *atp-image
    command: ["atp-sim", "up", "--mode", "client", "--connect", "tcp/zenohd:7447",
              "--no-multicast-scouting", "--robot", "lwr4"]

  # --- The secured cell of docs/deploy.md, with zenohd as its router: ----------------------------------
  #   docker compose --profile cell up router-a service-cell sim-cell
  # (name the services: the plain ones above also publish port 7447). Needs ./deploy/zenoh/secrets/
  # (gitignored; it becomes /etc/atp/zenoh in the containers) with ca.pem, router.pem/.key (issued
  # with --host router-a and the host name stations use), service.pem/.key, arm.pem/.key and users.txt,
  # made as docs/deploy.md shows, readable by the containers' user; and the passwords in .env:
  # ATP_ROUTER_PASSWORD, ATP_SERVICE_PASSWORD, ATP_ARM_PASSWORD. Not run by the tests (no Docker on the
  # machine that wrote it); tests/test_cell.py runs the same configs with atp-router.
  router-a:
    profiles: ["cell"]
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/atp/deploy/zenoh/router.json5",
              "--cfg", "transport/auth/usrpwd/password:\"${ATP_ROUTER_PASSWORD:?set it in .env}\""]
    volumes:
      - ./deploy/zenoh:/atp/deploy/zenoh:ro
      - ./deploy/zenoh/secrets:/etc/atp/zenoh:ro
    ports:
      - "7447:7447"     # zenoh over TLS only; no REST plugin on a secured router (docs/deploy.md)

  service-cell:
    <<: *atp-image
    profiles: ["cell"]
    depends_on: [router-a]
    command: ["atp-service", "up", "--config", "/atp/deploy/zenoh/service.json5", "--connect", "tls/router-a:7447",
              "--cfg", "transport/auth/usrpwd/password:\"${ATP_SERVICE_PASSWORD:?set it in .env}\"",
              "--model-store", "/atp/model_store"]
    volumes:
      - ./deploy/zenoh/secrets:/etc/atp/zenoh:ro
    stop_signal: SIGTERM
    stop_grace_period: 15s

  sim-cell:
    <<: *atp-image
    profiles: ["cell"]
    depends_on: [router-a]
    command: ["atp-sim", "up", "--robot", "lwr4", "--config", "/atp/deploy/zenoh/arm.json5", "--connect", "tls/router-a:7447",
              "--cfg", "transport/auth/usrpwd/password:\"${ATP_ARM_PASSWORD:?set it in .env}\""]
    volumes:
      - ./deploy/zenoh/secrets:/etc/atp/zenoh:ro
