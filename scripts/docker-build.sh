#!/usr/bin/env bash
# Build the app image (and a Redis image where Docker Hub's is out of reach) from this tree.
#   scripts/docker-build.sh [TAG]          TAG default inspection-planner:latest
# BASE_IMAGE: default python:3.11-slim-bookworm when the engine has it or can pull it, else a
# Debian bookworm base made by scripts/docker-base.sh (cached as a local image).
# The machine's pip configuration and CA bundle are passed as build secrets (never in a layer).
set -euo pipefail
cd "$(dirname "$0")/.."
TAG="${1:-inspection-planner:latest}"
REDIS_TAG="${REDIS_IMAGE:-inspection-planner-redis:latest}"
read -r CLIENT MODE < <(bash scripts/docker-engine.sh)
say() { echo "docker-build: $*" >&2; }

if [ -z "${BASE_IMAGE:-}" ]; then
    BASE_IMAGE=python:3.11-slim-bookworm
    if ! docker image inspect "$BASE_IMAGE" >/dev/null 2>&1 && ! timeout 60 docker pull -q "$BASE_IMAGE" >/dev/null 2>&1; then
        BASE_IMAGE=inspection-planner-base:bookworm
        say "Docker Hub unreachable: base image $BASE_IMAGE from Debian's archive"
        bash scripts/docker-base.sh "$BASE_IMAGE" >&2
    fi
fi

secrets="$(mktemp -d /tmp/docker-build-secrets.XXXXXX)"
trap 'rm -rf "$secrets"' EXIT
# Only the index settings pip needs over the network (the host's file:// indexes and wheel
# folders do not exist inside the build).
index_url="$(python3 -m pip config get global.index-url 2>/dev/null || true)"
{
    echo "[global]"
    [ -n "$index_url" ] && echo "index-url = $index_url"
    echo "timeout = 120"
} >"$secrets/pip.conf"
cacert="${PIP_CERT:-${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}}"
[ -f "$cacert" ] && cp "$cacert" "$secrets/ca.crt" || : >"$secrets/ca.crt"

build() {  # build DOCKERFILE TAG
    local args=(build --network host -f "$1" -t "$2" --build-arg "BASE_IMAGE=$BASE_IMAGE"
        --secret "id=pipconf,src=$secrets/pip.conf" --secret "id=cacert,src=$secrets/ca.crt" .)
    if [ "$MODE" = buildx ]; then
        "$CLIENT" buildx build --load "${args[@]:1}"
    else
        DOCKER_BUILDKIT=1 "$CLIENT" "${args[@]}"
    fi
}
say "building $TAG from $BASE_IMAGE"
build Dockerfile "$TAG"
if [[ "$REDIS_TAG" != redis:* ]]; then  # Docker Hub's redis needs no build
    say "building $REDIS_TAG"
    build docker/redis.Dockerfile "$REDIS_TAG"
fi
