# The web app's image: API, viewer, RQ workers and distributed agents all run from it.
#
#   docker build -t inspection-planner .                     # from Docker Hub's python image
#   scripts/docker-build.sh                                  # where Docker Hub is unreachable:
#                                                            # a Debian base from debootstrap
#
# Two stages: `build` makes /opt/venv with the runtime dependencies only (no dev extras, no
# browser, no redis-server -- Redis is its own service); the final stage copies that venv and
# the sources and runs as an unprivileged user. The machine's pip configuration and CA bundle
# reach pip as build secrets (`--secret id=pipconf,src=... --secret id=cacert,src=...`): they
# are mounted for one RUN and are in no layer.
ARG BASE_IMAGE=python:3.11-slim-bookworm

# The runtime requirements alone (core + web + distributed), read from pyproject.toml: the
# install layer below is reused as long as they do not change (not on every pyproject edit).
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml /tmp/pyproject.toml
RUN python3 -c "import tomllib; p = tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']; \
reqs = p['dependencies'] + [r for extra in ('web', 'distributed') for r in p['optional-dependencies'][extra]]; \
open('/tmp/requirements.txt', 'w').write(chr(10).join(sorted(reqs)) + chr(10))"

FROM ${BASE_IMAGE} AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1 DEBIAN_FRONTEND=noninteractive
WORKDIR /opt/inspection-planner
RUN python3 -m venv /opt/venv
COPY --from=requirements /tmp/requirements.txt /tmp/requirements.txt
RUN --mount=type=secret,id=pipconf --mount=type=secret,id=cacert \
    set -e; \
    if [ -s /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi; \
    if [ -s /run/secrets/cacert ]; then export PIP_CERT=/run/secrets/cacert; fi; \
    /opt/venv/bin/pip install -q --upgrade pip setuptools wheel; \
    /opt/venv/bin/pip install -q -r /tmp/requirements.txt
COPY pyproject.toml README.md ./
COPY planner planner
COPY app app
COPY static static
COPY assets assets
COPY scripts scripts
# The project itself, editable at the path the final stage keeps (app/ and planner/ find
# static/ and assets/ beside them).
RUN --mount=type=secret,id=pipconf --mount=type=secret,id=cacert \
    set -e; \
    if [ -s /run/secrets/pipconf ]; then export PIP_CONFIG_FILE=/run/secrets/pipconf; fi; \
    if [ -s /run/secrets/cacert ]; then export PIP_CERT=/run/secrets/cacert; fi; \
    /opt/venv/bin/pip install -q --no-deps --no-build-isolation -e .; \
    /opt/venv/bin/pip uninstall -q -y pip wheel

FROM ${BASE_IMAGE}
ARG DEBIAN_FRONTEND=noninteractive
# Shared libraries of open3d (libusb, libGL/EGL, X11 client libs), and nothing else.
RUN apt-get update -qq \
    && apt-get install -y -qq --no-install-recommends libusb-1.0-0 libgl1 libegl1 libgomp1 >/dev/null \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb
RUN groupadd --system --gid 10001 planner \
    && useradd --system --uid 10001 --gid planner --home-dir /home/planner --create-home planner \
    && mkdir -p /data && chown planner:planner /data
COPY --from=build /opt/venv /opt/venv
COPY --from=build /opt/inspection-planner /opt/inspection-planner
WORKDIR /opt/inspection-planner
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    NUMBA_CACHE_DIR=/tmp/numba \
    INSPECTION_PLANNER_DATA_DIR=/data
USER planner
VOLUME ["/data"]
EXPOSE 8000 8080
# The API's health route (compose overrides this for the viewer and the workers).
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=5 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status == 200 else 1)"]
CMD ["inspection-planner", "serve", "--host", "0.0.0.0", "--port", "8000"]
