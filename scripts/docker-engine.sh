#!/usr/bin/env bash
# Make sure a Docker engine answers: start dockerd (Debian's docker.io, installed when absent
# and we are root) when no daemon is running; docker-compose likewise. Prints the docker client to use for BuildKit
# builds on stdout; exits 3 with one line on stderr when no engine can run here.
set -euo pipefail
log="${DOCKERD_LOG:-/tmp/dockerd.log}"
say() { echo "docker-engine: $*" >&2; }
if ! command -v dockerd >/dev/null 2>&1 && ! docker info >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then say "no docker engine and not root (cannot install docker.io)"; exit 3; fi
    say "installing Debian's docker.io"
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        docker.io >/dev/null; } || { say "apt-get install docker.io failed"; exit 3; }
fi
if ! docker info >/dev/null 2>&1; then
    if [ "$(id -u)" -ne 0 ]; then say "dockerd is not running and we are not root"; exit 3; fi
    say "starting dockerd (log: $log)"
    nohup dockerd >"$log" 2>&1 &
    for _ in $(seq 1 60); do docker info >/dev/null 2>&1 && break; sleep 0.5; done
    docker info >/dev/null 2>&1 || { say "dockerd did not start: $(tail -3 "$log" | tr '\n' ' ')"; exit 3; }
fi
# Compose: the plug-in, or Debian's docker-compose (1.29), installed when absent.
if ! docker compose version >/dev/null 2>&1 && ! command -v docker-compose >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ]; then
        say "installing Debian's docker-compose"
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            docker-compose >/dev/null; } || say "apt-get install docker-compose failed"
    fi
fi
# A client that builds with BuildKit (RUN --mount secrets): one with the buildx plug-in, or
# one older than 23 (built-in BuildKit with DOCKER_BUILDKIT=1), e.g. Debian's /usr/bin/docker.
for client in docker /usr/bin/docker; do
    command -v "$client" >/dev/null 2>&1 || continue
    if "$client" buildx version >/dev/null 2>&1; then echo "$client buildx"; exit 0; fi
    major="$("$client" version --format '{{.Client.Version}}' 2>/dev/null | cut -d. -f1)"
    if [ -n "$major" ] && [ "$major" -lt 23 ] 2>/dev/null; then echo "$client builtin"; exit 0; fi
done
say "no docker client can build with BuildKit (install docker-buildx or Debian's docker.io)"
exit 3
