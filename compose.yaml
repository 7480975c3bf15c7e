# First draft of the docker deployment (a later issue makes it real and tests it).
# One router; every service is a client of it (multicast scouting does not cross docker networks).
# Scale a service with e.g. `docker compose up --scale perception=3`: replicas share its queryable.
x-python-service: &python-service
  build:
    context: .
    dockerfile: docker/python.Dockerfile
    args:
      BASE_IMAGE: ${LTODO_PYTHON_BASE:-python:3.11-slim-bookworm}
  image: ltodo-python:dev
  environment:
    LTODO_CONNECT: tcp/router:7447
  depends_on: [router]
  restart: unless-stopped

services:
  router:
    image: ltodo-python:dev
    command: ["services.cli", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["127.0.0.1:7447:7447"]
  executor:
    build:
      context: .
      dockerfile: docker/executor.Dockerfile
      args:
        BASE_IMAGE: ${LTODO_RUNTIME_BASE:-debian:bookworm-slim}
    environment:
      LTODO_CONNECT: tcp/router:7447
    depends_on: [router]
  simulator:
    <<: *python-service
    command: ["services.simulator"]
  perception:
    <<: *python-service
    command: ["services.perception"]
  topology:
    <<: *python-service
    command: ["services.topology"]
  policy:
    <<: *python-service
    command: ["services.policy"]
  recorder:
    <<: *python-service
    command: ["services.recorder", "--out-dir", "/recordings"]
    volumes: ["./recordings:/recordings"]
