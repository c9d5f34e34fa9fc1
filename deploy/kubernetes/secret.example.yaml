# EXAMPLE ONLY: REPLACE THE VALUE BEFORE USE, AND NEVER COMMIT REAL KEYS.
# The shape of the Secret that deployment.yaml reads (MOTIONGLOT_API_KEYS and the file
# /etc/motionglot/api-keys/api-keys). Rather than editing this file, create the Secret from
# generated keys (deploy/README.md, "API keys"):
#   kubectl -n motionglot create secret generic motionglot-api-keys \
#     --from-literal=api-keys="$(openssl rand -hex 32),$(openssl rand -hex 32)"
apiVersion: v1
kind: Secret
metadata:
  name: motionglot-api-keys
  labels:
    app.kubernetes.io/name: motionglot
  annotations:
    motionglot.example/placeholder: "true: replace api-keys before use"
type: Opaque
stringData:
  # Comma-separated keys, no spaces.
  api-keys: "REPLACE-ME-example-key-1,REPLACE-ME-example-key-2"
