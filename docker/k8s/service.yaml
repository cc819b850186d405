apiVersion: v1
kind: Service
metadata:
  name: fisheyedet
  labels: {app.kubernetes.io/name: fisheyedet}
spec:
  selector: {app.kubernetes.io/name: fisheyedet}
  ports:
    - {name: http, port: 8080, targetPort: http}
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
