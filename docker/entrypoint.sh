#!/bin/sh
# noe's container entrypoint: the first argument names a role, the NOE_* environment variables
# become its flags, and any further arguments are appended to them (they win, being last).
#
#   serve    noe serve          NOE_ZENOH_MODE, NOE_ZENOH_CONNECT, NOE_ZENOH_LISTEN, NOE_PREFIX,
#                               NOE_HTTP_HOST, NOE_HTTP_PORT, NOE_TERRAIN (empty: embedded default),
#                               NOE_TOKEN_FILE, NOE_ALLOW_ORIGIN, NOE_ALLOW_HOST, NOE_ZENOH_CONFIG
#   console  noe console        NOE_ZENOH_CONNECT, NOE_PREFIX, NOE_CONSOLE_HOST, NOE_CONSOLE_PORT,
#                               NOE_TOKEN_FILE, NOE_ZENOH_CONFIG
#   scheduler  dask scheduler   NOE_SCHEDULER_PORT (default 8786): the head of the collection cluster
#   worker   dask worker        NOE_SCHEDULER (default tcp://scheduler:8786), NOE_WORKER_PROCESSES
#                               (default 1): processes of one task at a time, each with its own
#                               expert and renderer (`noe collect|evaluate|reproduce --cluster ...`)
#            both over TLS only when NOE_DASK_TLS_CA_FILE, NOE_DASK_TLS_CERT and NOE_DASK_TLS_KEY name
#            the authority, this node's certificate and its key (then NOE_SCHEDULER is tls://...)
#   *        run as given       e.g. `docker run IMAGE noe terrain info /data/T.tif`
#
# docs/deploying.md says what each of the access variables guards.
# The same script runs outside Docker (tests/docker/ runs it with the compose file's values).
set -eu

role="${1:-serve}"
[ "$#" -gt 0 ] && shift

# a Dask node speaks TLS alone when NOE_DASK_TLS_CERT names its certificate
TLS_CA="${NOE_DASK_TLS_CA_FILE:-}" TLS_CERT="${NOE_DASK_TLS_CERT:-}" TLS_KEY="${NOE_DASK_TLS_KEY:-}"
if [ -n "$TLS_CERT" ] && { [ -z "$TLS_CA" ] || [ -z "$TLS_KEY" ]; }; then
  echo "noe-entrypoint: NOE_DASK_TLS_CERT needs NOE_DASK_TLS_CA_FILE and NOE_DASK_TLS_KEY too" >&2
  exit 2
fi

case "$role" in
  serve)
    [ -n "${NOE_ZENOH_LISTEN:-}" ] && set -- --listen "$NOE_ZENOH_LISTEN" "$@"
    [ -n "${NOE_TERRAIN:-}" ] && set -- --terrain "$NOE_TERRAIN" "$@"
    [ -n "${NOE_ALLOW_ORIGIN:-}" ] && set -- --allow-origin "$NOE_ALLOW_ORIGIN" "$@"
    [ -n "${NOE_ALLOW_HOST:-}" ] && set -- --allow-host "$NOE_ALLOW_HOST" "$@"
    [ -n "${NOE_TOKEN_FILE:-}" ] && set -- --token-file "$NOE_TOKEN_FILE" "$@"
    [ -n "${NOE_ZENOH_CONFIG:-}" ] && set -- --zenoh-config "$NOE_ZENOH_CONFIG" "$@"
    exec noe serve --mode "${NOE_ZENOH_MODE:-client}" --connect "${NOE_ZENOH_CONNECT:?}" \
      --prefix "${NOE_PREFIX:-noe}" --http-host "${NOE_HTTP_HOST:-0.0.0.0}" \
      --http-port "${NOE_HTTP_PORT:-8765}" "$@"
    ;;
  console)
    [ -n "${NOE_TOKEN_FILE:-}" ] && set -- --token-file "$NOE_TOKEN_FILE" "$@"
    [ -n "${NOE_ZENOH_CONFIG:-}" ] && set -- --zenoh-config "$NOE_ZENOH_CONFIG" "$@"
    exec noe console --connect "${NOE_ZENOH_CONNECT:?}" --prefix "${NOE_PREFIX:-noe}" \
      --host "${NOE_CONSOLE_HOST:-0.0.0.0}" --port "${NOE_CONSOLE_PORT:-8080}" "$@"
    ;;
  scheduler)
    [ -n "$TLS_CERT" ] && set -- --protocol tls --tls-ca-file "$TLS_CA" --tls-cert "$TLS_CERT" --tls-key "$TLS_KEY" "$@"
    # every interface of the container, on the compose network of its own (docs/deploying.md)
    exec dask scheduler --host 0.0.0.0 --port "${NOE_SCHEDULER_PORT:-8786}" \
      --no-dashboard "$@"
    ;;
  worker)
    [ -n "$TLS_CERT" ] && set -- --protocol tls --tls-ca-file "$TLS_CA" --tls-cert "$TLS_CERT" --tls-key "$TLS_KEY" "$@"
    exec dask worker "${NOE_SCHEDULER:-tcp://scheduler:8786}" --nworkers "${NOE_WORKER_PROCESSES:-1}" \
      --nthreads 1 --no-dashboard "$@"
    ;;
  *)
    exec "$role" "$@"
    ;;
esac
