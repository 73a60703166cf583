# demsweep workers: a Deployment (scale with `kubectl scale deploy/demsweep-worker
# --replicas=N`). They need HTTP to the Service only; the work token comes from the Secret
# demsweep-tokens (README.md: kubectl create secret). Settled beds go to an emptyDir.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: demsweep-worker
  labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: worker }
spec:
  replicas: 2
  selector:
    matchLabels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: worker }
  template:
    metadata:
      labels: { app.kubernetes.io/name: demsweep, app.kubernetes.io/component: worker }
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      # SIGTERM: the worker checkpoints, uploads the checkpoint and gives its lease back.
      terminationGracePeriodSeconds: 300
      containers:
        - name: worker
          image: demsweep:latest
          command: ["demsweep"]
          args: ["worker", "--server", "$(DEMSWEEP_SERVER)", "--threads", "4", "--name", "$(POD_NAME)"]
          env:
            - name: DEMSWEEP_SERVER
              value: http://demsweep-server:8080
            # Read by the worker as --token.
            - name: DEMSWEEP_TOKEN
              valueFrom:
                secretKeyRef: { name: demsweep-tokens, key: work }
            - name: DEMSWEEP_BED_CACHE
              value: /cache/beds
            - name: POD_NAME
              valueFrom:
                fieldRef: { fieldPath: metadata.name }
          resources:
            # Keep --threads equal to the CPU request.
            requests: { cpu: "4", memory: 2Gi }
            limits: { cpu: "4", memory: 4Gi }
          volumeMounts:
            - { name: beds, mountPath: /cache/beds }
      volumes:
        - name: beds
          emptyDir: { sizeLimit: 10Gi }
