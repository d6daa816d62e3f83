# Distributed set-up: API, live viewer, RQ planning workers and Redis on one Docker host
# (or, with the same images, on several). The one-machine default needs none of this:
# `inspection-planner serve` runs the API, the viewer and embedded workers (no Redis).
#
#   docker compose up --build                      # API :8000, viewer :8080, 2 workers
#   docker compose up --scale worker=4             # more planning workers
#   docker compose --profile mission up            # + a distributed ch. 7 inspection:
#                                                  #   4 agent processes and an observer
#   scripts/docker-build.sh && REDIS_IMAGE=inspection-planner-redis:latest \
#       docker-compose up -d --scale worker=2      # where Docker Hub is out of reach
#                                                  #   (Debian base; Debian's docker-compose 1.29)
#
# Exposure: the API and viewer ports are published on 127.0.0.1 only. To publish them on
# every interface set PUBLISH_HOST=0.0.0.0 TOGETHER WITH INSPECTION_PLANNER_API_TOKEN
# (scripts/docker-compose.sh refuses the one without the other).
#
# API and workers share the `data` volume at the same path (/data): workers read the
# uploaded structure files from there; results travel back through Redis. Redis keeps its
# data in an append-only file on the `redis-data` volume, so a restart loses nothing (the
# workers re-register themselves anyway, and agents re-send what a Redis without its data
# lost -- see app/jobs/rq_engine.py and planner/distributed/link.py).

x-app: &app
  build:
    context: .
    dockerfile: Dockerfile
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
  image: ${APP_IMAGE:-inspection-planner:latest}
  volumes:
    - data:/data
  environment: &app-env
    INSPECTION_PLANNER_DATA_DIR: /data
    INSPECTION_PLANNER_TASK_ENGINE: rq
    INSPECTION_PLANNER_REDIS_URL: redis://redis:6379/0
    INSPECTION_PLANNER_RQ_QUEUE: inspection-plans
    INSPECTION_PLANNER_ALLOWED_HOSTS: "api,localhost,127.0.0.1,::1"  # the viewer reaches the API as http://api:8000
    INSPECTION_PLANNER_API_TOKEN:                # passed on from the host when set there
  depends_on:
    redis:
      condition: service_healthy
  restart: unless-stopped

# Redis answers and holds this mission's keys? (agents and observer of the profile "mission")
x-redis-check: &redis-check
  test: ["CMD", "python", "-c", "import redis; redis.Redis.from_url('redis://redis:6379/0', socket_timeout=3, socket_connect_timeout=3).ping()"]
  interval: 10s
  timeout: 5s
  retries: 3

services:
  redis:
    image: ${REDIS_IMAGE:-redis:7}
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "",
              "--dir", "/data", "--bind", "0.0.0.0", "--protected-mode", "no"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 2s
      retries: 30
    restart: unless-stopped

  api:
    <<: *app
    command: ["/opt/venv/bin/inspection-planner", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *app-env
      INSPECTION_PLANNER_VIEWER: "false"        # the viewer is its own service below
      INSPECTION_PLANNER_WORKERS: "2"           # RQ workers expected by /api/health
      INSPECTION_PLANNER_VIEWER_PORT: "8080"    # what the landing page links to
    ports:
      - "${PUBLISH_HOST:-127.0.0.1}:${API_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 60s

  viewer:
    <<: *app
    # The viewer is a client of the API over HTTP (it follows /api/plans/{id}/events).
    # PUBLIC_API_URL: the API as a browser on the host reaches it (the viewer's links).
    command: ["/opt/venv/bin/python", "-c",
              "import os, time; from app.viewer.app import start_viewer; start_viewer(api_url='http://api:8000', host='0.0.0.0', port=8080, token_required=bool(os.environ.get('INSPECTION_PLANNER_API_TOKEN')), public_api_url=os.environ['PUBLIC_API_URL']); time.sleep(10**9)"]
    environment:
      <<: *app-env
      PUBLIC_API_URL: "http://127.0.0.1:${API_PORT:-8000}"
    depends_on:
      api:
        condition: service_healthy
    ports:
      - "${PUBLISH_HOST:-127.0.0.1}:${VIEWER_PORT:-8080}:8080"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8080), timeout=4).close()"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 60s

  worker:
    <<: *app
    # PlanWorker: RQ's worker that registers itself again after Redis lost its data.
    command: ["/opt/venv/bin/rq", "worker", "--worker-class", "app.jobs.rq_engine.PlanWorker",
              "--worker-ttl", "30", "--url", "redis://redis:6379/0", "inspection-plans"]
    deploy:
      replicas: 2
    healthcheck:
      # registered in Redis under this container's host name
      test: ["CMD", "python", "-m", "app.jobs.rq_engine", "healthcheck", "redis://redis:6379/0", "inspection-plans"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 30s

  # --- a distributed chapter 7 inspection (profile "mission"): one process per UAV ---
  agent0: &agent
    <<: *app
    profiles: ["mission"]
    restart: "no"
    healthcheck: *redis-check
    command: ["/opt/venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "0", "--speedup", "1"]
  agent1:
    <<: *agent
    command: ["/opt/venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "1", "--speedup", "1", "--start-delay", "2"]
  agent2:
    <<: *agent
    command: ["/opt/venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "2", "--speedup", "1", "--start-delay", "4"]
  agent3:
    <<: *agent
    command: ["/opt/venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "3", "--speedup", "1", "--start-delay", "6"]
  observer:
    <<: *agent
    command: ["/opt/venv/bin/inspection-planner", "observe",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--publish", "--events", "/data/compose-demo-events.jsonl",
              "--out", "/data/compose-demo-summary.json"]

volumes:
  data:
  redis-data:
