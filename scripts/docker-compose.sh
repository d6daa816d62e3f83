#!/usr/bin/env bash
# docker-compose.yml with the exposure rule enforced: ports on 127.0.0.1 unless an API token
# is configured. `scripts/docker-compose.sh up -d` etc. (any compose arguments).
# PUBLISH_HOST=0.0.0.0 needs INSPECTION_PLANNER_API_TOKEN; with a token and no PUBLISH_HOST
# the ports stay on 127.0.0.1 (publishing is a choice, not a default).
set -euo pipefail
cd "$(dirname "$0")/.."
host="${PUBLISH_HOST:-127.0.0.1}"
case "$host" in
    127.*|localhost|::1) ;;
    *)
        if [ -z "${INSPECTION_PLANNER_API_TOKEN:-}" ]; then
            echo "docker-compose: PUBLISH_HOST=$host publishes the API without a token; set INSPECTION_PLANNER_API_TOKEN" >&2
            exit 2
        fi ;;
esac
export PUBLISH_HOST="$host"
if docker compose version >/dev/null 2>&1; then exec docker compose "$@"; fi
exec docker-compose "$@"
