# KEDA scales the workers on the farm's outstanding tasks: queued plus running. Queue length
# alone scales late and scales down too early: at the end of a job the queue is empty while the
# last tasks still run, and a burst of tasks shows up in the queue only after the running ones
# were already taken. The API's /metrics gauge hiviz_tasks_outstanding is that sum (one worker
# per outstanding task, capped by maxReplicaCount); the Redis list triggers are a floor that
# keeps scaling on queued work if the API cannot be reached (the HPA takes the largest).
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: hiviz-worker
spec:
  scaleTargetRef:
    name: hiviz-worker
    # The Redis triggers read REDIS_PASSWORD from this container's environment.
    envSourceContainerName: worker
  pollingInterval: 10
  # (cooldownPeriod only delays a scale to zero, which minReplicaCount 1 rules out; scale-down
  # waits are the HPA's stabilization window below.)
  # One warm worker: it also runs the farm's heartbeat reaper and reconciler.
  minReplicaCount: 1
  maxReplicaCount: 32
  fallback:
    failureThreshold: 3
    replicas: 4
  advanced:
    horizontalPodAutoscalerConfig:
      behavior:
        scaleUp:
          stabilizationWindowSeconds: 0
          policies:
            - type: Percent
              value: 100
              periodSeconds: 15
            - type: Pods
              value: 8
              periodSeconds: 15
          selectPolicy: Max
        scaleDown:
          # Tasks come and go in bursts (one per window and chunk): do not flap.
          stabilizationWindowSeconds: 300
          policies:
            - type: Pods
              value: 2
              periodSeconds: 60
  triggers:
    - type: metrics-api
      name: outstanding-tasks
      metricType: AverageValue
      metadata:
        url: http://hiviz-api.hiviz.svc:8000/metrics
        format: prometheus
        valueLocation: hiviz_tasks_outstanding
        targetValue: "1"
        activationTargetValue: "0"
    - type: redis
      name: queued-high
      metricType: AverageValue
      metadata:
        address: hiviz-redis.hiviz.svc:6379
        passwordFromEnv: REDIS_PASSWORD
        listName: rq:queue:hiviz-high
        listLength: "1"
    - type: redis
      name: queued-normal
      metricType: AverageValue
      metadata:
        address: hiviz-redis.hiviz.svc:6379
        passwordFromEnv: REDIS_PASSWORD
        listName: rq:queue:hiviz-normal
        listLength: "1"
    - type: redis
      name: queued-low
      metricType: AverageValue
      metadata:
        address: hiviz-redis.hiviz.svc:6379
        passwordFromEnv: REDIS_PASSWORD
        listName: rq:queue:hiviz-low
        listLength: "1"
