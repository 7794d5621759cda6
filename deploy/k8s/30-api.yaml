# The API: `doppel serve` without an embedded worker; the workers are 40-worker.yaml.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: api
  namespace: doppel
  labels:
    app.kubernetes.io/name: doppel-api
    app.kubernetes.io/part-of: doppel
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: doppel-api
      app.kubernetes.io/part-of: doppel
  template:
    metadata:
      labels:
        app.kubernetes.io/name: doppel-api
        app.kubernetes.io/part-of: doppel
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: api
          # REPLACE with your registry's copy of docker/api.Dockerfile's image.
          image: doppel/api:latest
          args: ["serve", "--host", "0.0.0.0", "--port", "8000", "--no-embedded-worker"]
          envFrom:
            - configMapRef:
                name: doppel-config
            - secretRef:
                name: doppel-secrets
          ports:
            - name: http
              containerPort: 8000
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 20
            timeoutSeconds: 5
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            # Uploads are spooled here (DOPPEL_SPOOL_DIR) before they go to S3.
            - name: var
              mountPath: /var/lib/doppel
      volumes:
        - name: var
          emptyDir:
            sizeLimit: 20Gi
---
apiVersion: v1
kind: Service
metadata:
  name: api
  namespace: doppel
  labels:
    app.kubernetes.io/name: doppel-api
    app.kubernetes.io/part-of: doppel
spec:
  selector:
    app.kubernetes.io/name: doppel-api
    app.kubernetes.io/part-of: doppel
  ports:
    - name: http
      port: 80
      targetPort: http
