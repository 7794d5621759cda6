# A GPU worker (docker/worker-cuda.Dockerfile), applied on its own:
#   kubectl apply -f deploy/k8s/gpu/worker-gpu.yaml
# Needs the NVIDIA device plugin (or GPU operator) and a driver that supports CUDA 13.0.
# It takes jobs from the same queue as the CPU workers.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker-gpu
  namespace: doppel
  labels:
    app.kubernetes.io/name: doppel-worker-gpu
    app.kubernetes.io/part-of: doppel
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: doppel-worker-gpu
      app.kubernetes.io/part-of: doppel
  template:
    metadata:
      labels:
        app.kubernetes.io/name: doppel-worker-gpu
        app.kubernetes.io/part-of: doppel
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 600
      # The label the NVIDIA GPU feature discovery puts on GPU nodes; REPLACE with your
      # cluster's own if it labels them otherwise.
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: worker
          # REPLACE with your registry's copy of docker/worker-cuda.Dockerfile's image.
          image: doppel/worker-cuda:latest
          args: ["worker"]
          envFrom:
            - configMapRef:
                name: doppel-config
            - secretRef:
                name: doppel-secrets
          env:
            - name: DOPPEL_DEVICE
              value: cuda
            - name: DOPPEL_TORCH_THREADS
              value: "4"
          resources:
            requests:
              cpu: "4"
              memory: 8Gi
              nvidia.com/gpu: 1
            limits:
              cpu: "4"
              memory: 16Gi
              nvidia.com/gpu: 1
          volumeMounts:
            - name: var
              mountPath: /var/lib/doppel
      volumes:
        - name: var
          emptyDir:
            sizeLimit: 50Gi
