FROM python:3.11-slim-bookworm
WORKDIR /opt/inspection-planner
COPY . .
# The same set-up script the README's commands run.
RUN bash scripts/setup.sh
ENV INSPECTION_PLANNER_DATA_DIR=/data
EXPOSE 8000 8080
CMD [".venv/bin/inspection-planner", "serve", "--host", "0.0.0.0"]
