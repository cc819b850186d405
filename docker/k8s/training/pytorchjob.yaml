# Multi-node training on Kubeflow's training operator (PyTorchJob, kubeflow.org/v1): one master
# and WORKERS workers, each a node with 8 GPUs running torchrun with one process per GPU. The
# operator sets MASTER_ADDR, MASTER_PORT, WORLD_SIZE (nodes) and RANK (node rank) for torchrun,
# which starts the processes and sets their RANK/LOCAL_RANK/WORLD_SIZE. train.py joins them with
# NCCL; --batch is the global batch (the sum over all 32 processes here), so --lr needs no
# scaling (docs/training.md). The data and the output live on a shared volume: rank 0 alone
# writes /data/runs/paper/, and a restarted pod resumes from last.pt there (preemption-safe:
# SIGTERM saves first). Image: docker/Dockerfile.train.
apiVersion: kubeflow.org/v1
kind: PyTorchJob
metadata:
  name: fisheyedet-train-paper
  labels:
    app.kubernetes.io/name: fisheyedet-train
spec:
  runPolicy:
    backoffLimit: 20
    cleanPodPolicy: Running
  pytorchReplicaSpecs:
    Master:
      replicas: 1
      restartPolicy: OnFailure
      template: &pod
        metadata:
          labels:
            app.kubernetes.io/name: fisheyedet-train
        spec:
          terminationGracePeriodSeconds: 120
          securityContext:
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            fsGroup: 10001
          containers:
            - name: pytorch
              image: fisheyedet-train:latest
              imagePullPolicy: IfNotPresent
              command: ["torchrun"]
              args:
                - --nproc_per_node=8
                - train.py
                - --data=/data/train
                - --val=/data/val
                - --out=/data/runs/paper
                - --device=cuda
                - --amp=auto
                - --width=1.0
                - --head-width=0.3125
                - --input=544x288
                - --epochs=40
                - --batch=256
                - --lr=2e-3
                - --augment
                - --workers=6
                - --checkpoint-every=500
              resources:
                limits:
                  nvidia.com/gpu: 8
                  cpu: "64"
                  memory: 480Gi
                requests:
                  nvidia.com/gpu: 8
                  cpu: "48"
                  memory: 400Gi
              volumeMounts:
                - name: data
                  mountPath: /data
                - name: shm
                  mountPath: /dev/shm
              securityContext:
                allowPrivilegeEscalation: false
                readOnlyRootFilesystem: false
                capabilities:
                  drop: ["ALL"]
          volumes:
            - name: data
              persistentVolumeClaim:
                claimName: fisheyedet-train-data
            # DataLoader workers pass batches through shared memory; the default 64 MiB is too small.
            - name: shm
              emptyDir:
                medium: Memory
                sizeLimit: 32Gi
    Worker:
      replicas: 3
      restartPolicy: OnFailure
      template: *pod
