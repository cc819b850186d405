# The API keys fisheyedet accepts (FISHEYEDET_API_KEYS_FILE): one per line, at least 16
# printable characters, # starts a comment. Replace the placeholder before applying, e.g.
#   kubectl create secret generic fisheyedet-api-keys \
#     --from-literal=api-keys="$(openssl rand -hex 32)" --dry-run=client -o yaml | kubectl apply -f -
# Clients send `Authorization: Bearer KEY` (HTTP) or `authorization` metadata (gRPC).
apiVersion: v1
kind: Secret
metadata:
  name: fisheyedet-api-keys
  labels: {app.kubernetes.io/name: fisheyedet}
type: Opaque
stringData:
  api-keys: |
    # fleet tools
    REPLACE-ME-with-a-random-key-of-32-bytes
