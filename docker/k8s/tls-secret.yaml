# The serving certificate (FISHEYEDET_TLS_CERT / FISHEYEDET_TLS_KEY) for HTTPS and gRPC over TLS.
# Fill it from files:
#   kubectl create secret tls fisheyedet-tls --cert=server.crt --key=server.key
# or let cert-manager own it (it renews into the same Secret; fisheyedet re-reads the files):
#   apiVersion: cert-manager.io/v1
#   kind: Certificate
#   metadata: {name: fisheyedet}
#   spec:
#     secretName: fisheyedet-tls
#     dnsNames: [fisheyedet, fisheyedet.default.svc]
#     issuerRef: {name: cluster-issuer, kind: ClusterIssuer}
# Empty as committed: fisheyedet refuses to start on it ("--tls-cert …: no PEM certificates").
apiVersion: v1
kind: Secret
metadata:
  name: fisheyedet-tls
  labels: {app.kubernetes.io/name: fisheyedet}
type: kubernetes.io/tls
data:
  tls.crt: ""
  tls.key: ""
