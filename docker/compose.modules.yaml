# ANGEL's modules as services of their own: the router, the Monitor (with the run store), the
# NetMaker, the Executor and a scalable pool of workers, each in its own container. Docker
# restarts whichever one dies; the others carry on and the run completes.
#
#   docker compose -f docker/compose.modules.yaml up -d --build
#   docker compose -f docker/compose.modules.yaml up -d --scale worker=4
#
# compose.yaml is the simpler layout (one coordinator container that starts the router and the
# modules itself). See docker/README.md. On a real network turn TLS on (the README's hardening section).
name: angel-modules

x-angel-image: &angel-image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: angel:local
  init: true               # a small init as PID 1: forwards SIGTERM, reaps children
  restart: unless-stopped

services:
  router:
    <<: *angel-image
    entrypoint: ["python", "-m", "angel.router"]
    # 0.0.0.0 *inside the container*: the other services reach it as tcp/router:7447
    command: ["--listen", "tcp/0.0.0.0:7447"]
    expose:
      - "7447"
    ports:
      - "127.0.0.1:7447:7447"   # for `angel submit/status --connect tcp/127.0.0.1:7447` on the host

  monitor:
    <<: *angel-image
    depends_on: [router]
    command: ["monitor", "--connect", "tcp/router:7447", "--runs", "/runs"]
    volumes:
      - runs:/runs
    stop_grace_period: 30s

  netmaker:
    <<: *angel-image
    depends_on: [router]
    # it reads each run's data files where the Monitor did (the same volume, read-only) and keeps
    # the data sets it makes, served to the workers, on a volume of its own
    command: ["netmaker", "--connect", "tcp/router:7447", "--data-root", "/runs", "--data-dir", "/data"]
    volumes:
      - runs:/runs:ro
      - netmaker:/data

  executor:
    <<: *angel-image
    depends_on: [router]
    command: ["executor", "--connect", "tcp/router:7447"]

  worker:
    <<: *angel-image
    depends_on: [router]
    # Replicas share the host's cores: keep replicas x threads <= cores (ANGEL_WORKER_THREADS).
    command: ["worker", "--connect", "tcp/router:7447", "--policy", "always",
              "--threads", "${ANGEL_WORKER_THREADS:-1}"]
    deploy:
      replicas: 2
    stop_grace_period: 90s   # SIGTERM: a worker checkpoints and hands back its jobs first

volumes:
  runs:
  netmaker:
