# fisheyedet + Prometheus (+ Grafana with the stage-latency dashboard).
#   docker compose -f docker/compose.yaml up --build
# HTTP localhost:8080, gRPC localhost:50051, Prometheus localhost:9090, Grafana localhost:3000.
services:
  fisheyedet:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: fisheyedet:latest
    ports:
      - "8080:8080"
      - "50051:50051"
    environment:
      FISHEYEDET_MAX_BATCH: "8"
      FISHEYEDET_MAX_QUEUE_DELAY_MS: "5"
      FISHEYEDET_MAX_QUEUE: "64"
    stop_grace_period: 30s
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v3.5.0
    command: ["--config.file=/etc/prometheus/prometheus.yml"]
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on:
      - fisheyedet

  grafana:
    image: grafana/grafana:12.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
