#!/usr/bin/env bash
# noe's compose stack on this machine; `make docker-up`, `make docker-down` and `make docker-test`
# call it.
#
#   docker/stack.sh up             # dockerd (started, docker.io installed if missing), images, stack
#   docker/stack.sh down           # every container of the stack removed; the dockerd `up` started stopped
#   docker/stack.sh compose ARGS   # docker-compose with the stack's project name and files
#
# `up` checks before it starts anything: the host ports are free, the disk has room, and root
# is at hand if dockerd must be started. Then it starts dockerd if none answers, builds the images
# (BuildKit, the wheels kept in a cache mount), starts the router, NOE_SERVERS servers and the console,
# and waits for their health checks. Any failure is one line on stderr (exit 2), and nothing it
# started is left running.
#
# Settings (environment; the compose file's own are in docker/env.example):
#   NOE_BASE                 auto (default): registry if python:3.11-slim can be pulled, else local
#                            registry: python:3.11-slim and eclipse/zenoh from the public registry
#                            local: a Debian base made here with mmdebstrap, the router from the zenoh wheel
#   COMPOSE_PROJECT_NAME     compose project (default noe)
#   NOE_DOCKER_MIN_FREE_GB   free space `up` wants on Docker's disk before it builds (default 8; a first build leaves 3.7 GB)
#   NOE_UP_TIMEOUT_S         seconds the services get to become healthy (default 300)
set -Eeuo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PROJECT="${COMPOSE_PROJECT_NAME:-noe}"
PUBLISH_HOST="${NOE_PUBLISH_HOST:-127.0.0.1}"
BASE_IMAGE="noe-base:bookworm"
DOCKERD_PIDFILE="/run/noe-dockerd.pid"
DOCKERD_LOG="/var/log/noe-dockerd.log"
BUILD_LOG="${TMPDIR:-/tmp}/noe-docker-build-${PROJECT}.log"
STARTED_DOCKERD=""
STARTED_STACK=""

say() { echo "noe docker: $*" >&2; }

# One line, then undo whatever this run started (the EXIT trap), exit 2.
die() {
  say "$*"
  exit 2
}

cleanup() {
  local status=$?
  trap - EXIT
  if [ "$status" -ne 0 ]; then
    [ -n "$STARTED_STACK" ] && compose --profile collect down --remove-orphans --timeout 10 >/dev/null 2>&1 || true
    [ -n "$STARTED_DOCKERD" ] && stop_dockerd >/dev/null 2>&1 || true
  fi
  exit "$status"
}

load() { cut -d' ' -f1-3 /proc/loadavg; }

# --- preflight: nothing is started before these pass -------------------------------------------

port_free() {
  python3 -c "import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
try:
    s.bind((sys.argv[1], int(sys.argv[2])))
except OSError:
    sys.exit(1)" "$PUBLISH_HOST" "$1"
}

check_ports() {
  if docker_reachable && [ -n "$(compose ps -q 2>/dev/null)" ]; then
    return  # the stack is up already: its own containers hold the ports, and `up` updates it
  fi
  local spec var port
  for spec in NOE_ZENOH_PORT:7447 NOE_CONSOLE_PORT:8080; do
    var="${spec%%:*}"; port="${!var:-${spec#*:}}"
    port_free "$port" || die "port $PUBLISH_HOST:$port is in use ($var): stop what listens there, or set $var=ANOTHER_PORT"
  done
  local range="${NOE_HTTP_PORTS:-8765-8774}" free=0 p
  for p in $(seq "${range%-*}" "${range#*-}"); do port_free "$p" && free=$((free + 1)); done
  [ "$free" -ge "${NOE_SERVERS:-2}" ] \
    || die "only $free of the ports $range are free on $PUBLISH_HOST for ${NOE_SERVERS:-2} servers (NOE_HTTP_PORTS): free some, or set NOE_HTTP_PORTS=FIRST-LAST"
}

check_disk() {
  local want="${NOE_DOCKER_MIN_FREE_GB:-8}" dir
  dir="$(docker_reachable && docker info --format '{{.DockerRootDir}}' 2>/dev/null || echo /var/lib/docker)"
  while [ ! -d "$dir" ]; do dir="$(dirname "$dir")"; done
  local free_kb; free_kb="$(df -Pk "$dir" | awk 'NR == 2 {print $4}')"
  local free_gb=$((free_kb / 1024 / 1024))
  [ "$free_gb" -ge "$want" ] \
    || die "only $free_gb GB free on $dir, and building the images wants $want GB: free space (docker system prune -a, or elsewhere), or set NOE_DOCKER_MIN_FREE_GB"
}

# --- dockerd -----------------------------------------------------------------------------------

docker_reachable() { command -v docker >/dev/null 2>&1 && timeout 20 docker info >/dev/null 2>&1; }

APT_UPDATED=""
apt_install() {
  say "installing Debian packages: $*"
  local log="${TMPDIR:-/tmp}/noe-docker-apt.log"
  { [ -n "$APT_UPDATED" ] || apt-get update -qq; } >"$log" 2>&1 && APT_UPDATED=1 \
    && DEBIAN_FRONTEND=noninteractive NEEDRESTART_MODE=a apt-get install -y -qq "$@" >>"$log" 2>&1 \
    || die "apt-get install $* failed ($(tail -1 "$log")): install them yourself and run again"
}

# A user who is not root can only use a dockerd that lets them in: say so before the disk check,
# whose figure would not help them.
check_access() {
  [ "$(id -u)" -eq 0 ] && return
  docker_reachable && return
  local sock="${DOCKER_HOST:-unix:///var/run/docker.sock}"
  sock="${sock#unix://}"
  [ -S "$sock" ] && die "dockerd at $sock does not let you in: add yourself to the docker group (sudo usermod -aG docker \$USER, then log in again), or run as root"
  die "dockerd is not running and starting it needs root: run \`sudo make docker-up\`, or start Docker yourself (sudo systemctl start docker)"
}

ensure_dockerd() {
  docker_reachable && return
  command -v dockerd >/dev/null 2>&1 || apt_install docker.io
  say "starting dockerd (log: $DOCKERD_LOG)"
  setsid dockerd >"$DOCKERD_LOG" 2>&1 </dev/null &
  echo $! >"$DOCKERD_PIDFILE"
  STARTED_DOCKERD=1
  local i
  for i in $(seq 60); do
    docker_reachable && return
    kill -0 "$(cat "$DOCKERD_PIDFILE")" 2>/dev/null || break
    sleep 1
  done
  die "dockerd did not start: $(grep -v '^$' "$DOCKERD_LOG" | tail -1)"
}

# Stops the dockerd `up` started, unless containers other than the stack's still run on it.
stop_dockerd() {
  [ -f "$DOCKERD_PIDFILE" ] || return 0
  local pid; pid="$(cat "$DOCKERD_PIDFILE")"
  if ! kill -0 "$pid" 2>/dev/null; then rm -f "$DOCKERD_PIDFILE"; return 0; fi
  if [ -n "$(docker ps -q 2>/dev/null)" ]; then
    say "leaving dockerd (pid $pid) running: other containers use it"
    return 0
  fi
  kill "$pid"
  local i
  for i in $(seq 30); do kill -0 "$pid" 2>/dev/null || break; sleep 1; done
  rm -f "$DOCKERD_PIDFILE"
  say "stopped dockerd (pid $pid)"
}

# --- images ------------------------------------------------------------------------------------

# registry or local, from NOE_BASE; auto asks the registry for python:3.11-slim.
choose_base() {
  case "${NOE_BASE:-auto}" in
    registry|local) echo "${NOE_BASE}" ;;
    auto)
      if docker image inspect python:3.11-slim >/dev/null 2>&1 \
         || timeout 60 docker pull -q python:3.11-slim >/dev/null 2>&1; then
        echo registry
      else
        echo local
      fi ;;
    *) die "NOE_BASE must be auto, registry or local, got '${NOE_BASE}'" ;;
  esac
}

# noe-base:bookworm from Debian's own packages: python3 (3.11) and its venv module on a minimal
# bookworm, without docs or locales, trusting the CAs this machine adds (its TLS proxy's, if any).
ensure_local_base() {
  docker image inspect "$BASE_IMAGE" >/dev/null 2>&1 && return
  command -v mmdebstrap >/dev/null 2>&1 || apt_install mmdebstrap
  say "making $BASE_IMAGE from Debian's packages (mmdebstrap, about a minute)"
  local hooks=(--hook-dir=/usr/share/mmdebstrap/hooks/merged-usr)
  if [ -d /usr/local/share/ca-certificates ]; then
    hooks+=(--customize-hook='sync-in /usr/local/share/ca-certificates /usr/local/share/ca-certificates'
            --customize-hook='chroot "$1" update-ca-certificates >/dev/null')
  fi
  local exclude=() d
  for d in doc man locale info; do exclude+=(--dpkgopt="path-exclude=/usr/share/$d/*"); done
  mmdebstrap --quiet --variant=minbase --include=ca-certificates,python3,python3-venv "${hooks[@]}" "${exclude[@]}" \
      bookworm - "deb http://deb.debian.org/debian bookworm main" \
      "deb http://deb.debian.org/debian bookworm-updates main" \
      "deb http://deb.debian.org/debian-security bookworm-security main" 2>"$BUILD_LOG" \
    | docker import --change 'CMD ["/bin/bash"]' - "$BASE_IMAGE" >/dev/null \
    || die "could not make $BASE_IMAGE with mmdebstrap: $(tail -1 "$BUILD_LOG")"
}

# A docker client that builds with BuildKit, for docker-compose 1.x's CLI builds: one with the
# buildx plugin, or one from before 23.0 (BuildKit built in, e.g. Debian's docker.io 20.10).
buildkit_dir() {
  local d major
  for d in $(type -ap docker); do
    if "$d" buildx version >/dev/null 2>&1; then dirname "$d"; return; fi
    major="$("$d" version --format '{{.Client.Version}}' 2>/dev/null | cut -d. -f1)" || true
    if [ -n "$major" ] && [ "$major" -lt 23 ] 2>/dev/null; then dirname "$d"; return; fi
  done
  die "no docker client here builds with BuildKit: install the buildx plugin, or Debian's docker.io"
}

compose_files() {
  echo "-f $ROOT/docker/compose.yaml"
  [ "${BASE:-}" = local ] && echo "-f $ROOT/docker/compose.local.yaml"
  return 0
}

compose() {
  local cmd=(docker-compose)
  if docker compose version >/dev/null 2>&1; then cmd=(docker compose); fi
  # shellcheck disable=SC2046
  "${cmd[@]}" -p "$PROJECT" $(compose_files) "$@"
}

ensure_compose() {
  docker compose version >/dev/null 2>&1 || command -v docker-compose >/dev/null 2>&1 || {
    [ "$(id -u)" -eq 0 ] || die "neither \`docker compose\` nor docker-compose is installed: apt-get install docker-compose"
    apt_install docker-compose
  }
}

build() {
  say "building the images on the $BASE base (log: $BUILD_LOG)"
  local status=0 bk
  bk="$(buildkit_dir)"
  PATH="$bk:$PATH" COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1 \
    compose --profile collect build 2>&1 | tee "$BUILD_LOG" \
    | { grep -E '^(Building |#[0-9]+ \[|#[0-9]+ ERROR|ERROR)' || true; } >&2 || status=$?
  if grep -qi 'no space left on device' "$BUILD_LOG"; then
    die "the build ran out of disk space: free some (docker system prune -a, docker builder prune) and run again"
  fi
  local why
  why="$(grep -E '^#[0-9]+ [0-9.]+ .*(ERROR|[Ee]rror)' "$BUILD_LOG" | tail -1 | cut -d' ' -f3-)" || true
  [ -n "$why" ] || why="$(grep -E 'ERROR|[Ee]rror' "$BUILD_LOG" | tail -1)" || true
  [ "$status" -eq 0 ] || die "the image build failed: $why (full log: $BUILD_LOG)"
}

# --- the stack ---------------------------------------------------------------------------------

# Until every container of the stack is running and healthy; one line for the first that is not.
wait_healthy() {
  local deadline=$((SECONDS + ${NOE_UP_TIMEOUT_S:-300})) name status health waiting
  while :; do
    [ -n "$(compose ps -q)" ] || die "no container of the stack is running"
    waiting=""
    while read -r name status health; do
      case "$status $health" in
        "running healthy") ;;
        exited*|dead*|restarting*|*unhealthy)
          die "container ${name#/} failed ($status $health): $(docker logs --tail 1 "${name#/}" 2>&1)" ;;
        *) waiting="${waiting:-${name#/} $status $health}" ;;
      esac
    done < <(compose ps -q | xargs -r docker inspect --format \
               '{{.Name}} {{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}')
    [ -n "$waiting" ] || return 0
    [ "$SECONDS" -lt "$deadline" ] || die "not healthy after ${NOE_UP_TIMEOUT_S:-300} s: $waiting"
    sleep 2
  done
}

up() {
  trap cleanup EXIT
  trap 'say "unexpected failure at docker/stack.sh line $LINENO: $BASH_COMMAND"' ERR
  check_ports
  check_access
  check_disk
  ensure_dockerd
  ensure_compose
  local t0=$SECONDS load0; load0="$(load)"
  BASE="$(choose_base)"
  [ "$BASE" = local ] && ensure_local_base
  build
  local t1=$SECONDS
  STARTED_STACK=1
  compose up -d --no-build --remove-orphans 2>&1 | { grep -v 'port will clash' || true; } >&2 \
    || die "docker-compose up failed (see above)"
  wait_healthy
  say "up: build $((t1 - t0)) s (load before $load0), healthy $((SECONDS - t1)) s later (load $(load));" \
      "router tcp/$PUBLISH_HOST:${NOE_ZENOH_PORT:-7447}, console http://$PUBLISH_HOST:${NOE_CONSOLE_PORT:-8080}," \
      "${NOE_SERVERS:-2} servers; \`make docker-down\` stops it"
}

down() {
  if ! docker_reachable; then
    say "dockerd is not running: nothing to stop"
    return 0
  fi
  BASE=registry  # `down` finds the containers by project; the files only name the services
  compose --profile collect down --remove-orphans --timeout 20 2>&1 | grep -v '^$' >&2 || true
  local left; left="$(docker ps -aq --filter "label=com.docker.compose.project=$PROJECT")"
  [ -z "$left" ] || die "containers of $PROJECT remain after down: $(echo "$left" | tr '\n' ' ')"
  stop_dockerd
}

case "${1:-}" in
  up) up ;;
  down) down ;;
  compose) shift; BASE="$(docker_reachable && choose_base || echo registry)"; compose "$@" ;;
  *) echo "usage: docker/stack.sh up|down|compose ARGS..." >&2; exit 2 ;;
esac
