# A drive set over N pods: a Kubernetes Indexed Job (batch/v1, completionMode: Indexed). Pod K
# runs `fisheyedet process --shard K/N`; the shards split every recording's chunks of frame
# sets deterministically, so the N parts together are the whole run, each set once. Inputs and
# outputs are object-storage URLs (S3 here; gs:// and az:// work the same, with their
# credentials), so the pods share nothing but the bucket. A pod that dies (preemption, node
# loss) is restarted by the Job and resumes from the chunks it already wrote under
# OUT/_work/part-K-of-N/; each pod writes detections/part-K-of-N.parquet,
# annotations/<recording>.part-K-of-N.mcap and summary/part-K-of-N.json when it is done.
# Image: docker/Dockerfile (its ENTRYPOINT is the fisheyedet binary; graphs in /opt/fisheyedet/models).
apiVersion: batch/v1
kind: Job
metadata:
  name: fisheyedet-process-drives
  labels:
    app.kubernetes.io/name: fisheyedet-process
spec:
  completionMode: Indexed
  # N: change both together, and --shard's N below.
  completions: 8
  parallelism: 8
  # Retries per index: a pod resumes where it stopped, so a retry costs at most one chunk.
  backoffLimitPerIndex: 3
  maxFailedIndexes: 0
  podFailurePolicy:
    rules:
      # Exit code 2: the command line was wrong (bad option, unknown camera): retrying will not help.
      - action: FailJob
        onExitCodes:
          containerName: process
          operator: In
          values: [2]
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fisheyedet-process
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: process
          # Pin by digest in production (see deployment.yaml).
          image: fisheyedet:latest
          imagePullPolicy: IfNotPresent
          args:
            - process
            - --model=/opt/fisheyedet/models/polygon24.onnx
            - --out=s3://fleet-drives/results/polygon24
            - --shard=$(JOB_COMPLETION_INDEX)/8
            - --world
            - --batch=8
            - s3://fleet-drives/recordings/
          env:
            # Set by the Job controller for an Indexed Job; declared here so that args can use it.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            # Recordings are downloaded here one at a time before they are read.
            - {name: FISHEYEDET_CACHE, value: /cache}
            - {name: FISHEYEDET_INTRA_THREADS, value: "0"}
            - {name: AWS_REGION, value: eu-central-1}
            - name: AWS_ACCESS_KEY_ID
              valueFrom:
                secretKeyRef: {name: fisheyedet-drives-s3, key: access-key-id}
            - name: AWS_SECRET_ACCESS_KEY
              valueFrom:
                secretKeyRef: {name: fisheyedet-drives-s3, key: secret-access-key}
          resources:
            requests: {cpu: "8", memory: 8Gi, ephemeral-storage: 20Gi}
            limits: {cpu: "8", memory: 12Gi, ephemeral-storage: 40Gi}
          volumeMounts:
            - {name: cache, mountPath: /cache}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        # Room for the largest recording of the set.
        - name: cache
          emptyDir:
            sizeLimit: 40Gi
