# noe images: one multi-stage build. Each noe image installs only the extras its role needs
# (build arg NOE_EXTRAS) on a runtime with or without Mesa (NOE_RUNTIME); the router holds zenoh alone.
#
#   docker build -f docker/Dockerfile --target server  --build-arg NOE_EXTRAS=serve -t noe-server .
#   docker build -f docker/Dockerfile --target console --build-arg NOE_EXTRAS=console \
#                --build-arg NOE_RUNTIME=runtime -t noe-console .
#   docker build -f docker/Dockerfile --target worker  --build-arg NOE_EXTRAS= -t noe-worker .
#   docker build -f docker/Dockerfile --target scheduler --build-arg NOE_EXTRAS= \
#                --build-arg NOE_RUNTIME=runtime -t noe-scheduler .
#   docker build -f docker/Dockerfile --target router  -t noe-router .   # zenoh router (no registry)
#
# Without the build args every noe image holds everything (noe[all]) on the Mesa runtime.
# docker/compose.yaml sets them per service; `make docker-up` builds through it (docker/stack.sh).
# Build from the repository root (the context) with BuildKit: the wheels are kept in a cache mount,
# so rebuilds download nothing they already have.
# PYTHON_IMAGE is any Debian bookworm image with python3 and its venv module: python:3.11-slim
# from the registry, or the base docker/stack.sh makes from Debian's packages (noe-base:bookworm).
# Configuration is by NOE_* environment variables, turned into flags by docker/entrypoint.sh.

ARG PYTHON_IMAGE=python:3.11-slim
ARG NOE_RUNTIME=runtime-gl

# --- runtime: a non-root user and an empty venv ---------------------------------------------
FROM ${PYTHON_IMAGE} AS runtime
RUN python3 -m venv /opt/noe \
    && useradd --create-home --uid 10001 --shell /usr/sbin/nologin noe \
    && mkdir -p /data && chown noe:noe /data
ENV PATH=/opt/noe/bin:$PATH \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg

# --- runtime-gl: and Mesa's EGL, for MuJoCo's offscreen renders (server, worker) ------------
FROM runtime AS runtime-gl
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
       libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgomp1 \
    && apt-get clean && rm -rf /var/lib/apt/lists/*
ENV MUJOCO_GL=egl

# --- the dependency list, from pyproject.toml alone ------------------------------------------
# A stage of its own: editing pyproject.toml elsewhere (pytest, ruff) leaves the list, and with it
# the dependency layer below, unchanged.
FROM ${PYTHON_IMAGE} AS requirements
ARG NOE_EXTRAS=all
COPY pyproject.toml docker/requirements.py /tmp/
RUN python3 /tmp/requirements.py /tmp/pyproject.toml "${NOE_EXTRAS}" > /requirements.txt

# --- the noe wheel: the source stays in this stage, out of the images -------------------------
FROM ${PYTHON_IMAGE} AS wheel
WORKDIR /src
COPY pyproject.toml README.md noe.py ./
COPY terrains ./terrains
COPY models ./models
COPY server ./server
COPY console ./console
# A regular (not editable) wheel: the default terrain (terrains/data/) and the shipped
# checkpoints (models/checkpoints/) go into site-packages as package data.
RUN --mount=type=cache,target=/var/cache/noe-wheels \
    python3 -m venv /opt/build \
    && /opt/build/bin/pip download --quiet --dest /var/cache/noe-wheels "setuptools>=68" \
    && /opt/build/bin/pip install --quiet --no-index --find-links /var/cache/noe-wheels "setuptools>=68" \
    && /opt/build/bin/pip wheel --quiet --no-deps --no-build-isolation --wheel-dir /wheels .

# --- noe: its dependencies first, then the package --------------------------------------------
# A code change rebuilds the wheel and the one layer that installs it (seconds); a dependency
# change downloads only the wheels the cache mount does not have (pip download skips the rest).
FROM ${NOE_RUNTIME} AS noe
COPY --from=requirements /requirements.txt /tmp/requirements.txt
RUN --mount=type=cache,target=/var/cache/noe-wheels \
    pip download --quiet --dest /var/cache/noe-wheels -r /tmp/requirements.txt \
    && pip install --no-index --find-links /var/cache/noe-wheels -r /tmp/requirements.txt
RUN --mount=type=bind,from=wheel,source=/wheels,target=/tmp/wheels \
    pip install --no-deps /tmp/wheels/*.whl && noe --help >/dev/null
COPY docker/entrypoint.sh /usr/local/bin/noe-entrypoint
ENV NOE_PREFIX=noe \
    NOE_ZENOH_MODE=client \
    NOE_ZENOH_CONNECT=tcp/router:7447 \
    NOE_ZENOH_LISTEN= \
    NOE_HTTP_HOST=0.0.0.0 \
    NOE_HTTP_PORT=8765 \
    NOE_CONSOLE_HOST=0.0.0.0 \
    NOE_CONSOLE_PORT=8080
USER noe
WORKDIR /data
ENTRYPOINT ["noe-entrypoint"]

# --- the planning server ------------------------------------------------------------------
FROM noe AS server
EXPOSE 8765
# with NOE_TOKEN_FILE, the check sends the token as any client must; a server cut off from the
# router it is configured to reach (router_connected false) is unhealthy: it serves nobody over zenoh
HEALTHCHECK --interval=5s --timeout=5s --start-period=300s --retries=3 \
    CMD ["python", "-c", "import json, os, sys, urllib.request; t = os.environ.get('NOE_TOKEN_FILE'); h = {'Authorization': 'Bearer ' + open(t).read().strip()} if t else {}; health = json.load(urllib.request.urlopen(urllib.request.Request('http://127.0.0.1:%s/healthz' % os.environ['NOE_HTTP_PORT'], headers=h), timeout=4)); sys.exit('unhealthy: the server does not reach its zenoh router' if health.get('router_connected') is False else 0)"]
CMD ["serve"]

# --- the viser console (a zenoh client of the servers) ------------------------------------
FROM noe AS console
EXPOSE 8080
# with NOE_TOKEN_FILE, the page's token form (401) is the page being up
HEALTHCHECK --interval=5s --timeout=5s --start-period=300s --retries=3 \
    CMD ["python", "-c", "import http.client, os; c = http.client.HTTPConnection('127.0.0.1', int(os.environ['NOE_CONSOLE_PORT']), timeout=4); c.request('GET', '/'); s = c.getresponse().status; assert s == 200 or (s == 401 and os.environ.get('NOE_TOKEN_FILE')), s"]
CMD ["console"]

# --- the head of the collection cluster: a Dask scheduler -------------------------------------
# noe installed (the core), as the scheduler unpickles the task graphs the clients send.
FROM noe AS scheduler
EXPOSE 8786
CMD ["scheduler"]

# --- a Dask worker: collects trajectories and plans expert pairs (expert + rendering) --------
FROM noe AS worker
CMD ["worker"]

# --- a zenoh router from the eclipse-zenoh wheel, where eclipse/zenoh cannot be pulled ------
FROM ${PYTHON_IMAGE} AS router
ARG ZENOH_VERSION=1.10.2
RUN --mount=type=cache,target=/var/cache/noe-wheels \
    python3 -m venv /opt/zenoh \
    && /opt/zenoh/bin/pip download --quiet --dest /var/cache/noe-wheels "eclipse-zenoh==${ZENOH_VERSION}" \
    && /opt/zenoh/bin/pip install --no-index --find-links /var/cache/noe-wheels "eclipse-zenoh==${ZENOH_VERSION}" \
    && useradd --uid 10001 --shell /usr/sbin/nologin zenoh
COPY docker/zenoh_router.py /opt/zenoh/zenoh_router.py
USER zenoh
EXPOSE 7447
HEALTHCHECK --interval=5s --timeout=5s --start-period=60s --retries=3 \
    CMD ["/opt/zenoh/bin/python", "/opt/zenoh/zenoh_router.py", "--check", "tcp/127.0.0.1:7447"]
ENTRYPOINT ["/opt/zenoh/bin/python", "/opt/zenoh/zenoh_router.py"]
CMD ["--listen", "tcp/[::]:7447", "--no-multicast-scouting"]
