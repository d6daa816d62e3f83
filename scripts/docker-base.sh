#!/usr/bin/env bash
# A base image for the Dockerfile's ARG BASE_IMAGE where Docker Hub is not reachable: a minimal
# Debian bookworm with python3 from Debian's archive (debootstrap), imported as a local image.
# Cached: does nothing when the image already exists.  Usage: scripts/docker-base.sh [TAG]
set -euo pipefail
TAG="${1:-${BASE_IMAGE:-inspection-planner-base:bookworm}}"
DOCKER="${DOCKER:-docker}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
if "$DOCKER" image inspect "$TAG" >/dev/null 2>&1; then
    echo "docker-base: $TAG already present"
    exit 0
fi
command -v debootstrap >/dev/null || {
    echo "docker-base: installing debootstrap"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap >/dev/null
}
root="$(mktemp -d /tmp/docker-base.XXXXXX)"
trap 'rm -rf "$root"' EXIT
echo "docker-base: debootstrap bookworm into $root"
# python3-venv: the image's build stage makes /opt/venv; ca-certificates: pip's TLS.
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$root" "$MIRROR" \
    >"$root.log" 2>&1 || { tail -20 "$root.log"; exit 1; }
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
echo "docker-base: importing as $TAG"
tar -C "$root" -c . | "$DOCKER" import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' - "$TAG"
rm -f "$root.log"
