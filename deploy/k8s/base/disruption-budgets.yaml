# Voluntary disruptions (node drains, upgrades) take workers one at a time, each after its
# warm shutdown has handed back its task, and always leave one API pod serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: hiviz-worker
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-worker
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: hiviz-api
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-api
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: hiviz-redis
spec:
  # A single Redis: a drain must wait for an operator (the farm survives a restart, but jobs
  # stall while it is away).
  maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-redis
