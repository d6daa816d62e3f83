# Distributed set-up: API, live viewer, RQ planning workers and Redis on one Docker host
# (or, with the same images, on several). The one-machine default needs none of this:
# `inspection-planner serve` runs the API, the viewer and embedded workers (no Redis).
#
#   docker compose up --build                      # API :8000, viewer :8080, 2 workers
#   docker compose up --scale worker=4             # more planning workers
#   docker compose --profile mission up            # + a distributed ch. 7 inspection:
#                                                  #   4 agent processes and an observer
#
# API and workers share the `data` volume at the same path (/data): workers read the
# uploaded structure files from there; results travel back through Redis.

x-app: &app
  build:
    context: .
    dockerfile: Dockerfile
  image: inspection-planner:latest
  volumes:
    - data:/data
  environment: &app-env
    INSPECTION_PLANNER_DATA_DIR: /data
    INSPECTION_PLANNER_TASK_ENGINE: rq
    INSPECTION_PLANNER_REDIS_URL: redis://redis:6379/0
    INSPECTION_PLANNER_RQ_QUEUE: inspection-plans
  depends_on:
    redis:
      condition: service_healthy
  restart: unless-stopped

services:
  redis:
    image: redis:7
    command: ["redis-server", "--save", "", "--appendonly", "no"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      timeout: 2s
      retries: 30
    restart: unless-stopped

  api:
    <<: *app
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "serve", "--host", "0.0.0.0",
              "--port", "8000"]
    environment:
      <<: *app-env
      INSPECTION_PLANNER_VIEWER: "false"        # the viewer is its own service below
      INSPECTION_PLANNER_WORKERS: "2"           # RQ workers expected by /api/health
      INSPECTION_PLANNER_VIEWER_PORT: "8080"    # what the landing page links to
    ports:
      - "8000:8000"

  viewer:
    <<: *app
    # The viewer is a client of the API over HTTP (it follows /api/plans/{id}/events).
    command: ["/opt/inspection-planner/.venv/bin/python", "-c",
              "import time; from app.viewer.app import start_viewer; start_viewer(api_url='http://api:8000', host='0.0.0.0', port=8080, structure_dirs=['/data/structures']); time.sleep(10**9)"]
    depends_on:
      - api
    ports:
      - "8080:8080"

  worker:
    <<: *app
    command: ["/opt/inspection-planner/.venv/bin/rq", "worker", "--url", "redis://redis:6379/0",
              "inspection-plans"]
    deploy:
      replicas: 2

  # --- a distributed chapter 7 inspection (profile "mission"): one process per UAV ---
  agent0: &agent
    <<: *app
    profiles: ["mission"]
    restart: "no"
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "0", "--speedup", "1"]
  agent1:
    <<: *agent
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "1", "--speedup", "1", "--start-delay", "2"]
  agent2:
    <<: *agent
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "2", "--speedup", "1", "--start-delay", "4"]
  agent3:
    <<: *agent
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "agent",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--agent", "3", "--speedup", "1", "--start-delay", "6"]
  observer:
    <<: *agent
    command: ["/opt/inspection-planner/.venv/bin/inspection-planner", "observe",
              "assets/scenarios/thesis_ch7_sinusoid.json", "--repository", "redis://redis:6379/0",
              "--mission", "compose-demo", "--publish", "--events", "/data/compose-demo-events.jsonl",
              "--out", "/data/compose-demo-summary.json"]

volumes:
  data:
