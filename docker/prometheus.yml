global:
  scrape_interval: 5s
scrape_configs:
  - job_name: fisheyedet
    metrics_path: /metrics
    static_configs:
      # fisheyedet's admin port (FISHEYEDET_ADMIN in compose.yaml), not the public one.
      - targets: ["fisheyedet:9091"]
