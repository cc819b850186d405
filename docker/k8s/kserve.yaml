# For teams on KServe: fisheyedet as a custom ServingRuntime and one InferenceService per graph
# folder. KServe routes to the container's HTTP port, where fisheyedet speaks the Open
# Inference Protocol (v2: /v2/models/{name}/infer, health, metadata) beside its own /v1 API.
apiVersion: serving.kserve.io/v1alpha1
kind: ServingRuntime
metadata:
  name: fisheyedet
spec:
  supportedModelFormats:
    - {name: fisheyedet-onnx, version: "1", autoSelect: true}
  protocolVersions: [v2]
  containers:
    - name: kserve-container
      image: fisheyedet:latest
      args: ["serve", "--models", "/mnt/models", "--http", "0.0.0.0:8080"]
      ports:
        - {containerPort: 8080, protocol: TCP}
      resources:
        requests: {cpu: "2", memory: 1Gi}
        limits: {cpu: "2", memory: 2Gi}
---
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: fisheyedet
spec:
  predictor:
    model:
      modelFormat: {name: fisheyedet-onnx}
      runtime: fisheyedet
      protocolVersion: v2
      # A folder of contract-conformant .onnx graphs (models/README.md).
      storageUri: pvc://fisheyedet-models/models
