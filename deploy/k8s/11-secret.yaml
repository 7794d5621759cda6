# REPLACE every value below before applying (or create the Secret yourself:
#   kubectl -n doppel create secret generic doppel-secrets \
#     --from-literal=DOPPEL_S3_ACCESS_KEY=... --from-literal=DOPPEL_S3_SECRET_KEY=... \
#     --from-literal=DOPPEL_API_KEY_HASHES='["<sha256 hex>"]'
# and skip this file). A hash comes from `doppel keys hash TOKEN`.
apiVersion: v1
kind: Secret
metadata:
  name: doppel-secrets
  namespace: doppel
  labels:
    app.kubernetes.io/part-of: doppel
type: Opaque
stringData:
  DOPPEL_S3_ACCESS_KEY: REPLACE_ME_S3_ACCESS_KEY
  DOPPEL_S3_SECRET_KEY: REPLACE_ME_S3_SECRET_KEY
  # A JSON list of SHA-256 hex digests of the accepted API keys.
  DOPPEL_API_KEY_HASHES: '["REPLACE_ME_SHA256_HEX_OF_AN_API_KEY"]'
