# One Redis with an append-only file on a persistent volume. The farm requires noeviction (the
# workers refuse to start otherwise); everysec fsync loses at most a second on a crash, and the
# reconciler re-enqueues whatever Redis lost from the job manifests in storage. To use an
# external Redis instead, delete this file from the kustomization and point HIVIZ_REDIS_URL at it.
apiVersion: v1
kind: Service
metadata:
  name: hiviz-redis
  labels:
    app.kubernetes.io/name: hiviz-redis
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: hiviz-redis
  ports:
    - name: redis
      port: 6379
      targetPort: redis
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hiviz-redis
  labels:
    app.kubernetes.io/name: hiviz-redis
spec:
  serviceName: hiviz-redis
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-redis
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hiviz-redis
    spec:
      # The farm never talks to the Kubernetes API: no service-account token in its pods.
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      # SIGTERM makes Redis flush the append-only file; give it time on a large data set.
      terminationGracePeriodSeconds: 60
      containers:
        - name: redis
          image: redis:7.4-alpine
          # The image's working directory, /data, is where Redis keeps its append-only file.
          command: ["redis-server"]
          args:
            - --requirepass
            - $(REDIS_PASSWORD)
            - --appendonly
            - "yes"
            - --appendfsync
            - everysec
            - --maxmemory-policy
            - noeviction
            - --maxmemory
            - 1gb
            - --save
            - ""
          env:
            - name: REDIS_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: hiviz-redis
                  key: password
          ports:
            - name: redis
              containerPort: 6379
          readinessProbe:
            exec:
              command: ["sh", "-c", "redis-cli --no-auth-warning -a \"$REDIS_PASSWORD\" ping | grep -q PONG"]
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:
            tcpSocket:
              port: redis
            initialDelaySeconds: 20
            periodSeconds: 10
          # Twice maxmemory: rewriting the append-only file forks Redis, and the pages written
          # meanwhile are copied, up to the whole data set under load. At 1.5x the kernel could
          # kill Redis in the middle of a rewrite.
          resources:
            requests:
              cpu: 250m
              memory: 2Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
