# Farm workers: each pod is one `hiviz worker` process rendering one task at a time (a window
# over a chunk of frames). KEDA (worker-autoscaling.yaml) sets the replica count.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hiviz-worker
  labels:
    app.kubernetes.io/name: hiviz-worker
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-worker
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 25%
      maxSurge: 25%
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hiviz-worker
    spec:
      # The farm never talks to the Kubernetes API: no service-account token in its pods.
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # At least the longest task (HIVIZ_TASK_TIMEOUT = 1800 s) plus time to store its last
      # frame: scale-down waits for the running render instead of killing it.
      terminationGracePeriodSeconds: 1860
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: hiviz-worker
      containers:
        - name: worker
          image: hiviz-worker
          envFrom:
            - configMapRef:
                name: hiviz-config
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: hiviz-redis
                  key: password
            - name: HIVIZ_REDIS_URL
              value: redis://:$(REDIS_PASSWORD)@hiviz-redis:6379/0
          # No preStop hook: the kubelet's one SIGTERM to the worker (PID 1) is its warm
          # shutdown, which takes no new task and hands the running one back at its next frame
          # boundary with the frames rendered so far kept; the grace period above outlasts any
          # task. (A hook that sent it and waited for the worker to leave did the same, and
          # logged a FailedPreStopHook event on every clean stop; one that returned earlier
          # would have made the kubelet's SIGTERM a second, cold, one.)
          resources:
            # Sized in README.md ("Sizing workers"): one worker process plus one work horse, a 512x512
            # frame in 64-pixel windows of a ~10 MB scene pack, with room for larger scenes. The
            # request is the limit: a node is never promised more memory than its workers may use
            # (the planner admits jobs that fill HIVIZ_TASK_MEMORY_MB on every worker at once).
            requests:
              cpu: "1"
              memory: 3Gi
            limits:
              cpu: "2"
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: results
              mountPath: /data
            - name: cache
              mountPath: /cache
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: hiviz-results
        - name: cache
          emptyDir:
            sizeLimit: 20Gi
        - name: tmp
          emptyDir:
            sizeLimit: 10Gi
