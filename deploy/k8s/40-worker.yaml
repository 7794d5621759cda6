# CPU workers: `doppel worker` takes jobs from the Redis queue. Scale with `replicas`.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker
  namespace: doppel
  labels:
    app.kubernetes.io/name: doppel-worker
    app.kubernetes.io/part-of: doppel
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: doppel-worker
      app.kubernetes.io/part-of: doppel
  template:
    metadata:
      labels:
        app.kubernetes.io/name: doppel-worker
        app.kubernetes.io/part-of: doppel
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      # On SIGTERM the worker finishes its running job; one longer than this is killed
      # and the reaper marks it failed (worker_lost).
      terminationGracePeriodSeconds: 600
      containers:
        - name: worker
          # REPLACE with your registry's copy of docker/worker.Dockerfile's image.
          image: doppel/worker:latest
          args: ["worker"]
          envFrom:
            - configMapRef:
                name: doppel-config
            - secretRef:
                name: doppel-secrets
          env:
            - name: DOPPEL_DEVICE
              value: cpu
            # Match the CPU limit: torch would otherwise start a thread per node core.
            - name: DOPPEL_TORCH_THREADS
              value: "2"
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              cpu: "2"
              memory: 8Gi
          volumeMounts:
            # A job's working copy (DOPPEL_WORK_DIR) while it runs.
            - name: var
              mountPath: /var/lib/doppel
      volumes:
        - name: var
          emptyDir:
            sizeLimit: 20Gi
