# noe on one zenoh network: a router, planning servers that share the load, the console,
# and (profile "collect") a Dask cluster for collection and evaluation: scheduler + workers.
#
#   make docker-up / make docker-down          # what most people want: docker/stack.sh does the rest
#   docker compose -p noe -f docker/compose.yaml up --build -d          # router + 2 servers + console
#   NOE_SERVERS=4 docker compose -p noe -f docker/compose.yaml up -d     # more servers
#   docker compose -p noe -f docker/compose.yaml --profile collect up -d --scale worker=8
#   noe collect --cluster tcp://127.0.0.1:8786 ...                       # from the host
#
# Where the public registry cannot be reached, add `-f docker/compose.local.yaml` (stack.sh does
# so by itself): the images are built on a local Debian base and the router from the zenoh wheel.
# Builds need BuildKit (docker-compose 1.x: COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1).
# Every setting is an environment variable (or a line in docker/.env; see docker/env.example).
# Host ports bind to loopback unless NOE_PUBLISH_HOST says otherwise (e.g. 0.0.0.0); the Dask
# scheduler has its own NOE_SCHEDULER_PUBLISH_HOST, loopback too: reaching it is running code on
# every worker. Every container runs with no capabilities, no privilege gain, a read-only root
# (writable: tmpfs /tmp and home) and memory and process limits. docs/deploying.md has the rest
# (the token, TLS, access control).

x-noe-hardened: &noe-hardened
  init: true
  restart: unless-stopped
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  pids_limit: 1024

x-noe-common: &noe-common
  <<: *noe-hardened
  # caches (ONNX exports, Mesa's shaders, matplotlib) and scratch space, in memory
  tmpfs:
    - /tmp:size=512m,mode=1777
    - /home/noe:size=256m,uid=10001,gid=10001,mode=0700

x-noe-router: &noe-router
  router:
    condition: service_healthy

x-noe-zenoh: &noe-zenoh
  NOE_PREFIX: ${NOE_PREFIX:-noe}
  NOE_ZENOH_MODE: client
  NOE_ZENOH_CONNECT: tcp/router:7447

services:
  router:
    <<: *noe-hardened
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    # the official image runs as root unless told otherwise
    user: "65534:65534"
    mem_limit: ${NOE_ROUTER_MEMORY:-512m}
    command: ["--listen", "tcp/[::]:7447", "--no-multicast-scouting"]
    healthcheck:
      # a TCP connect with the image's busybox (the image has no zenoh client)
      test: ["CMD", "nc", "-z", "127.0.0.1", "7447"]
      interval: 5s
      timeout: 5s
      start_period: 60s
      retries: 3
    ports:
      - "${NOE_PUBLISH_HOST:-127.0.0.1}:${NOE_ZENOH_PORT:-7447}:7447"

  server:
    <<: *noe-common
    depends_on:
      <<: *noe-router
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: server
      args:
        # the policies on onnxruntime, from the shipped .onnx exports: no torch
        NOE_EXTRAS: serve
    image: noe-server:${NOE_TAG:-latest}
    command: ["serve"]
    environment:
      <<: *noe-zenoh
      NOE_HTTP_HOST: 0.0.0.0
      NOE_HTTP_PORT: "8765"
      NOE_TERRAIN: ${NOE_TERRAIN:-}
      NOE_TOKEN_FILE: ${NOE_TOKEN_FILE:-}
      NOE_ALLOW_ORIGIN: ${NOE_ALLOW_ORIGIN:-}
      NOE_ALLOW_HOST: ${NOE_ALLOW_HOST:-}
      NOE_ZENOH_CONFIG: ${NOE_ZENOH_CONFIG:-}
    mem_limit: ${NOE_SERVER_MEMORY:-8g}
    volumes:
      - ${NOE_DATA_DIR:-./data}:/data:ro
    deploy:
      replicas: ${NOE_SERVERS:-2}
    ports:
      - "${NOE_PUBLISH_HOST:-127.0.0.1}:${NOE_HTTP_PORTS:-8765-8774}:8765"

  console:
    <<: *noe-common
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: console
      args:
        NOE_EXTRAS: console
        # no Mesa: the console draws in the browser, it renders nothing itself
        NOE_RUNTIME: runtime
    image: noe-console:${NOE_TAG:-latest}
    command: ["console"]
    environment:
      <<: *noe-zenoh
      NOE_CONSOLE_HOST: 0.0.0.0
      NOE_CONSOLE_PORT: "8080"
      NOE_TOKEN_FILE: ${NOE_TOKEN_FILE:-}
      NOE_ZENOH_CONFIG: ${NOE_ZENOH_CONFIG:-}
    mem_limit: ${NOE_CONSOLE_MEMORY:-1g}
    depends_on:
      <<: *noe-router
      server:
        condition: service_healthy
    ports:
      - "${NOE_PUBLISH_HOST:-127.0.0.1}:${NOE_CONSOLE_PORT:-8080}:8080"

  scheduler:
    <<: *noe-common
    profiles: ["collect"]
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: scheduler
      args:
        # the core: the scheduler unpickles the task graphs, so it has noe, but renders nothing
        NOE_EXTRAS: ""
        NOE_RUNTIME: runtime
    image: noe-scheduler:${NOE_TAG:-latest}
    command: ["scheduler"]
    environment: &noe-dask-tls
      NOE_SCHEDULER_PORT: "8786"
      NOE_DASK_TLS_CA_FILE: ${NOE_DASK_TLS_CA_FILE:-}
      NOE_DASK_TLS_CERT: ${NOE_DASK_TLS_CERT:-}
      NOE_DASK_TLS_KEY: ${NOE_DASK_TLS_KEY:-}
    healthcheck:
      # a Dask client handshake with the scheduler, over TLS when it speaks TLS (importing
      # distributed takes a second: 15 s apart)
      test: ["CMD", "python", "-c", "import os; from distributed import Client; from models.cluster import cluster_security; a = ('tls' if os.environ['NOE_DASK_TLS_CERT'] else 'tcp') + '://127.0.0.1:8786'; Client(a, timeout=10, security=cluster_security(a)).close()"]
      interval: 15s
      timeout: 14s
      start_period: 120s
      retries: 3
    mem_limit: ${NOE_SCHEDULER_MEMORY:-2g}
    # its own network: only the workers (and the published port) reach it
    networks: [dask]
    ports:
      - "${NOE_SCHEDULER_PUBLISH_HOST:-127.0.0.1}:${NOE_SCHEDULER_PORT:-8786}:8786"

  worker:
    <<: *noe-common
    profiles: ["collect"]
    depends_on:
      scheduler:
        condition: service_healthy
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: worker
      args:
        # the core: the expert, rendering and dataset writing need no extra
        NOE_EXTRAS: ""
    image: noe-worker:${NOE_TAG:-latest}
    command: ["worker"]
    environment:
      <<: *noe-dask-tls
      NOE_SCHEDULER: ${NOE_SCHEDULER:-tcp://scheduler:8786}
      NOE_WORKER_PROCESSES: ${NOE_WORKER_PROCESSES:-1}
    mem_limit: ${NOE_WORKER_MEMORY:-8g}
    networks: [dask]

networks:
  # the Dask cluster's own: no zenoh service shares it, and it shares none of theirs
  dask: {}
