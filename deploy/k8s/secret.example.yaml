# The tokens as a Secret. Prefer creating it with kubectl (README.md); this file shows the
# shape only. The values must be tokens that the server's database knows: those printed by
# `demsweep token create --db /data/demsweep.db --role work` (only their hashes are stored).
apiVersion: v1
kind: Secret
metadata:
  name: demsweep-tokens
  labels: { app.kubernetes.io/name: demsweep }
type: Opaque
stringData:
  work: ds_REPLACE_WITH_A_WORK_TOKEN
  submit: ds_REPLACE_WITH_A_SUBMIT_TOKEN
