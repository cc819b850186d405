apiVersion: 1
providers:
  - name: fisheyedet
    folder: fisheyedet
    type: file
    options:
      path: /var/lib/grafana/dashboards
