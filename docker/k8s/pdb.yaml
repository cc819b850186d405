apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: fisheyedet
spec:
  minAvailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: fisheyedet}
