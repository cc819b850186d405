# The shared volume of pytorchjob.yaml: datasets (/data/train, /data/val, as `fisheyedet synth`
# or `import-woodscape` write them) and runs (/data/runs/…). Every node mounts it.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: fisheyedet-train-data
  labels:
    app.kubernetes.io/name: fisheyedet-train
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 2Ti
