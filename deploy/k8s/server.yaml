# demsweep server: one replica (it owns the SQLite file), Recreate so that two pods never
# open the database at once, a PersistentVolumeClaim for the database, a ClusterIP Service.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: demsweep-db
  labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: demsweep-server
  labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
  template:
    metadata:
      labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 30
      containers:
        - name: server
          image: demsweep:latest
          # In a pod the server must listen beyond loopback; the Service keeps it in-cluster.
          command:
            - demsweep
            - serve
            - --db
            - /data/demsweep.db
            - --listen
            - 0.0.0.0:8080
          ports:
            - { name: http, containerPort: 8080 }
          readinessProbe:
            httpGet: { path: /healthz, port: http }
            periodSeconds: 10
          livenessProbe:
            httpGet: { path: /healthz, port: http }
            initialDelaySeconds: 10
            periodSeconds: 30
          resources:
            requests: { cpu: 250m, memory: 256Mi }
            limits: { memory: 2Gi }
          volumeMounts:
            - { name: db, mountPath: /data }
      volumes:
        - name: db
          persistentVolumeClaim:
            claimName: demsweep-db
---
apiVersion: v1
kind: Service
metadata:
  name: demsweep-server
  labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
spec:
  selector: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: server }
  ports:
    - { name: http, port: 8080, targetPort: http }
