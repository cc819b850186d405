global:
  scrape_interval: 5s
scrape_configs:
  - job_name: fisheyedet
    metrics_path: /metrics
    static_configs:
      - targets: ["fisheyedet:8080"]
