# Non-secret settings, shared by the API and the workers (envFrom). Every key is a field
# of doppel.settings.Settings: DOPPEL_<FIELD upper>. Unset fields keep doppel/defaults.py.
apiVersion: v1
kind: ConfigMap
metadata:
  name: doppel-config
  namespace: doppel
  labels:
    app.kubernetes.io/part-of: doppel
data:
  DOPPEL_REDIS_URL: redis://redis:6379/0
  DOPPEL_QUEUE_NAME: doppel
  DOPPEL_STORAGE_BACKEND: s3
  # Empty means AWS; for SeaweedFS, MinIO or another S3-compatible server give its URL,
  # e.g. http://seaweedfs-s3.storage.svc:8333. Clients follow presigned download URLs to
  # this endpoint, so it must be reachable from them too.
  DOPPEL_S3_ENDPOINT_URL: ""
  # the endpoint clients download presigned URLs from, when it differs (empty: the same)
  DOPPEL_S3_PUBLIC_ENDPOINT_URL: ""
  DOPPEL_S3_BUCKET: doppel
  DOPPEL_S3_REGION: us-east-1
  # The base URL clients reach the API at (REPLACE with your Ingress host).
  DOPPEL_PUBLIC_URL: https://doppel.example.com
