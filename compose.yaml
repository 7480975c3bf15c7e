# The docker deployment. Build the images first: `bash scripts/build-images.sh` (no registry needed).
#
#   docker-compose up --exit-code-from episode        one headless untangling episode; its recording
#                                                     and HTML report land in ./recordings
#   docker-compose up -d --scale perception=3 router executor simulator perception topology policy recorder
#                                                     a long-running stack, trace requests spread over
#                                                     3 perception replicas (balanced, each served once)
#
# One router; every service is its client (multicast scouting does not cross docker networks).
# Configuration comes from the environment (LTODO_* variables, see README "Configuration") and from
# mounted files only (LTODO_CONFIG=/etc/ltodo/<service>.toml with ./config mounted, LTODO_USERS for
# the router's users file). Healthchecks ask each service's own status queryable (`ltodo health`).
# LTODO_SCENARIO, LTODO_SEED and LTODO_MAX_ACTIONS choose the episode.

x-python: &python
  image: ltodo-python:dev
  environment: &python-env
    LTODO_CONNECT: tcp/router:7447
  depends_on:
    router: { condition: service_healthy }
  volumes: ["${LTODO_CONFIG_DIR:-./config}:/etc/ltodo:ro"]
  restart: unless-stopped
  init: true
  stop_grace_period: 20s
  healthcheck: &health
    # this container's own instance (<service>-<hostname>-<pid>) must answer READY
    test: ["CMD-SHELL", "ltodo health \"$${LTODO_SERVICE}\" --instance \"$${LTODO_SERVICE}-$$(hostname)-*\""]
    interval: 5s
    timeout: 10s
    retries: 3
    start_period: 120s

services:
  router:
    image: ltodo-python:dev
    command: ["sh", "-c", "exec ltodo router --listen tcp/0.0.0.0:7447 $${LTODO_USERS:+--users $$LTODO_USERS}"]
    environment:
      LTODO_USERS: ${LTODO_USERS:-}
    volumes: ["${LTODO_CONFIG_DIR:-./config}:/etc/ltodo:ro"]
    ports: ["127.0.0.1:${LTODO_PORT:-7447}:7447"]
    restart: unless-stopped
    init: true
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2).close()"]
      interval: 2s
      timeout: 5s
      retries: 10

  executor:
    image: ltodo-executor:dev
    environment:
      LTODO_CONNECT: tcp/router:7447
      LTODO_INSTANCE: executor-1
      LTODO_PACE: ${LTODO_PACE:-lockstep}  # as fast as the lockstep simulator takes setpoints
      LTODO_ZENOH_USER: ${LTODO_EXECUTOR_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_EXECUTOR_PASSWORD:-}
    depends_on:
      router: { condition: service_healthy }
    restart: unless-stopped
    init: true
    healthcheck:  # the image has no shell: the executor asks its own status queryable
      test: ["CMD", "/usr/local/bin/executor-rs", "health"]
      interval: 5s
      timeout: 10s
      retries: 3
      start_period: 60s

  simulator:
    <<: *python
    command: ["python", "-m", "services.simulator"]
    environment:
      <<: *python-env
      LTODO_SERVICE: simulator
      LTODO_ZENOH_USER: ${LTODO_SIMULATOR_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_SIMULATOR_PASSWORD:-}

  perception:
    <<: *python
    command: ["python", "-m", "services.perception"]
    environment:
      <<: *python-env
      LTODO_SERVICE: perception
      LTODO_ZENOH_USER: ${LTODO_PERCEPTION_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_PERCEPTION_PASSWORD:-}

  topology:
    <<: *python
    command: ["python", "-m", "services.topology"]
    environment:
      <<: *python-env
      LTODO_SERVICE: topology
      LTODO_ZENOH_USER: ${LTODO_TOPOLOGY_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_TOPOLOGY_PASSWORD:-}

  policy:
    <<: *python
    command: ["python", "-m", "services.policy"]
    environment:
      <<: *python-env
      LTODO_SERVICE: policy
      LTODO_ZENOH_USER: ${LTODO_POLICY_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_POLICY_PASSWORD:-}

  recorder:
    <<: *python
    command: ["python", "-m", "services.recorder"]
    environment:
      <<: *python-env
      LTODO_SERVICE: recorder
      LTODO_OUT_DIR: /recordings
      LTODO_ZENOH_USER: ${LTODO_RECORDER_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_RECORDER_PASSWORD:-}
    volumes: ["${LTODO_CONFIG_DIR:-./config}:/etc/ltodo:ro", "${LTODO_RECORDINGS:-./recordings}:/recordings"]

  # One episode, then exit: `docker-compose up --exit-code-from episode`. It waits for every service
  # to be ready, runs the episode as the operator, and waits for its recording's report.
  episode:
    image: ltodo-python:dev
    command:
      - sh
      - -c
      - >-
        exec ltodo episode --connect tcp/router:7447 --recordings /recordings
        --scenario "$${LTODO_SCENARIO:-overhand}" --seed "$${LTODO_SEED:-1}"
        --max-actions "$${LTODO_MAX_ACTIONS:-12}"
    environment:
      LTODO_SCENARIO: ${LTODO_SCENARIO:-overhand}
      LTODO_SEED: ${LTODO_SEED:-1}
      LTODO_MAX_ACTIONS: ${LTODO_MAX_ACTIONS:-12}
      LTODO_ZENOH_USER: ${LTODO_OPERATOR_USER:-}
      LTODO_ZENOH_PASSWORD: ${LTODO_OPERATOR_PASSWORD:-}
    volumes: ["${LTODO_RECORDINGS:-./recordings}:/recordings:ro"]
    depends_on:
      router: { condition: service_healthy }
      executor: { condition: service_healthy }
      simulator: { condition: service_healthy }
      perception: { condition: service_healthy }
      topology: { condition: service_healthy }
      policy: { condition: service_healthy }
      recorder: { condition: service_healthy }
    init: true
    restart: "no"
