# Redis holds the queue and the job records (the API lists jobs from it): keep its data
# on a volume. Or point DOPPEL_REDIS_URL at a managed Redis (>= 6.2) and skip this file.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: redis-data
  namespace: doppel
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: redis
  namespace: doppel
  labels:
    app.kubernetes.io/name: redis
    app.kubernetes.io/part-of: doppel
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: redis
      app.kubernetes.io/part-of: doppel
  template:
    metadata:
      labels:
        app.kubernetes.io/name: redis
        app.kubernetes.io/part-of: doppel
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["--appendonly", "yes", "--save", ""]
          ports:
            - name: redis
              containerPort: 6379
          readinessProbe:
            exec:
              command: ["redis-cli", "ping"]
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: redis
            periodSeconds: 10
          resources:
            requests:
              cpu: 100m
              memory: 256Mi
            limits:
              memory: 1Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: redis-data
---
apiVersion: v1
kind: Service
metadata:
  name: redis
  namespace: doppel
  labels:
    app.kubernetes.io/name: redis
    app.kubernetes.io/part-of: doppel
spec:
  selector:
    app.kubernetes.io/name: redis
    app.kubernetes.io/part-of: doppel
  ports:
    - name: redis
      port: 6379
      targetPort: redis
