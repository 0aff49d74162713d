# A coordinator (with its router) and a scalable pool of workers on one Docker host.
#
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml up -d --scale worker=4
#
# See docker/README.md. On a real network turn TLS on (the README's hardening section).
name: angel

x-angel-image: &angel-image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: angel:local
  init: true               # a small init as PID 1: forwards SIGTERM to angel, reaps children
  restart: unless-stopped

services:
  coordinator:
    <<: *angel-image
    # Listening on 0.0.0.0 *inside the container*: the workers reach it over the compose
    # network as tcp/coordinator:7447.
    command: ["up", "--listen", "tcp/0.0.0.0:7447", "--runs", "/runs"]
    expose:
      - "7447"
    ports:
      # published on the host's loopback only, for `angel submit/status --connect tcp/127.0.0.1:7447`;
      # write "7447:7447" to let workers on other machines join (then turn TLS on)
      - "127.0.0.1:7447:7447"
    volumes:
      - runs:/runs
    stop_grace_period: 30s

  worker:
    <<: *angel-image
    depends_on:
      - coordinator
    # Replicas share the host's cores: keep replicas x threads <= cores (ANGEL_WORKER_THREADS).
    command:
      - worker
      - --connect
      - tcp/coordinator:7447
      - --policy
      - always
      - --threads
      - "${ANGEL_WORKER_THREADS:-1}"
    deploy:
      replicas: 2
    # SIGTERM makes a worker checkpoint and hand back its jobs (up to 60 s) before it exits.
    stop_grace_period: 90s

volumes:
  runs:
