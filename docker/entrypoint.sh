#!/bin/sh
# noe's container entrypoint: the first argument names a role, the NOE_* environment variables
# become its flags, and any further arguments are appended to them (they win, being last).
#
#   serve    noe serve          NOE_ZENOH_MODE, NOE_ZENOH_CONNECT, NOE_ZENOH_LISTEN, NOE_PREFIX,
#                               NOE_HTTP_HOST, NOE_HTTP_PORT, NOE_TERRAIN (empty: embedded default)
#   console  noe console        NOE_ZENOH_CONNECT, NOE_PREFIX, NOE_CONSOLE_HOST, NOE_CONSOLE_PORT
#   worker   noe cluster worker NOE_ZENOH_CONNECT, NOE_PREFIX, NOE_WORKER_PROCESSES (default 1)
#   *        run as given       e.g. `docker run IMAGE noe terrain info /data/T.tif`
#
# The same script runs outside Docker (tests/docker/ runs it with the compose file's values).
set -eu

role="${1:-serve}"
[ "$#" -gt 0 ] && shift

case "$role" in
  serve)
    [ -n "${NOE_ZENOH_LISTEN:-}" ] && set -- --listen "$NOE_ZENOH_LISTEN" "$@"
    [ -n "${NOE_TERRAIN:-}" ] && set -- --terrain "$NOE_TERRAIN" "$@"
    exec noe serve --mode "${NOE_ZENOH_MODE:-client}" --connect "${NOE_ZENOH_CONNECT:?}" \
      --prefix "${NOE_PREFIX:-noe}" --http-host "${NOE_HTTP_HOST:-0.0.0.0}" \
      --http-port "${NOE_HTTP_PORT:-8765}" "$@"
    ;;
  console)
    exec noe console --connect "${NOE_ZENOH_CONNECT:?}" --prefix "${NOE_PREFIX:-noe}" \
      --host "${NOE_CONSOLE_HOST:-0.0.0.0}" --port "${NOE_CONSOLE_PORT:-8080}" "$@"
    ;;
  worker)
    exec noe cluster worker --connect "${NOE_ZENOH_CONNECT:?}" --prefix "${NOE_PREFIX:-noe}" \
      --processes "${NOE_WORKER_PROCESSES:-1}" "$@"
    ;;
  *)
    exec "$role" "$@"
    ;;
esac
