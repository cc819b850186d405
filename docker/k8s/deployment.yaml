apiVersion: apps/v1
kind: Deployment
metadata:
  name: fisheyedet
  labels: {app.kubernetes.io/name: fisheyedet}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: fisheyedet}
  template:
    metadata:
      labels: {app.kubernetes.io/name: fisheyedet}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than --shutdown-timeout-s (25 s in the image) plus the preStop pause, so accepted
      # frame sets drain before the kubelet kills the pod.
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: fisheyedet
          image: fisheyedet:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            - {name: FISHEYEDET_MAX_BATCH, value: "8"}
            - {name: FISHEYEDET_MAX_QUEUE, value: "64"}
            - {name: FISHEYEDET_INTRA_THREADS, value: "1"}
            - {name: FISHEYEDET_SESSIONS_PER_MODEL, value: "2"}
          ports:
            - {name: http, containerPort: 8080}
            - {name: grpc, containerPort: 50051}
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          startupProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /health/live, port: http}
            periodSeconds: 10
            failureThreshold: 3
          # The same readiness over gRPC (grpc.health.v1), for clusters that probe gRPC:
          #   readinessProbe: {grpc: {port: 50051}, periodSeconds: 5}
          lifecycle:
            # Let endpoints drop the pod before SIGTERM turns readiness false.
            preStop:
              sleep: {seconds: 5}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: tmp
          emptyDir: {}
