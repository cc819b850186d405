# Scale on CPU (inference and decoding are CPU-bound here); queue depth from Prometheus via an
# adapter is the better signal where one is installed (fisheyedet_queue_depth).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: fisheyedet
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: fisheyedet}
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 120
