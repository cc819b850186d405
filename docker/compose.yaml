# fisheyedet + Prometheus (+ Grafana with the stage-latency dashboard).
#   docker compose -f docker/compose.yaml up --build
# HTTP localhost:8080, gRPC localhost:50051, Prometheus localhost:9090, Grafana localhost:3000.
# fisheyedet's admin port (metrics, reload) stays on the compose network: Prometheus scrapes
# fisheyedet:9091. For API keys and TLS, uncomment the lines below and put the files in
# docker/secrets/ (api-keys, tls.crt, tls.key). Base images: pin by digest for production
# (image: prom/prometheus:v3.5.0@sha256:… as `docker buildx imagetools inspect` prints it).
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
      FISHEYEDET_ADMIN: "0.0.0.0:9091"
      # Reload graphs dropped into a mounted models folder (SIGHUP does it too:
      # docker compose kill -s HUP fisheyedet).
      # FISHEYEDET_WATCH_MODELS: "true"
      # FISHEYEDET_API_KEYS_FILE: /run/secrets/api-keys
      # FISHEYEDET_TLS_CERT: /run/secrets/tls.crt
      # FISHEYEDET_TLS_KEY: /run/secrets/tls.key
      # FISHEYEDET_CORS_ORIGINS: "https://fleet-console.example"
    # secrets: [api-keys, tls.crt, tls.key]
    expose:
      - "9091"
    security_opt:
      - no-new-privileges:true
    read_only: true
    tmpfs:
      - /tmp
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

# secrets:
#   api-keys: {file: ./secrets/api-keys}
#   tls.crt: {file: ./secrets/tls.crt}
#   tls.key: {file: ./secrets/tls.key}
