apiVersion: v1
kind: Service
metadata:
  name: hiviz-api
  labels:
    app.kubernetes.io/name: hiviz-api
spec:
  selector:
    app.kubernetes.io/name: hiviz-api
  ports:
    - name: http
      port: 8000
      targetPort: http
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hiviz-api
  labels:
    app.kubernetes.io/name: hiviz-api
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: hiviz-api
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hiviz-api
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
      # preStop's 5 s, then uvicorn's 25 s for requests in flight (Dockerfile), with room to spare.
      terminationGracePeriodSeconds: 40
      containers:
        - name: api
          image: hiviz-api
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
            # The image runs uvicorn with --proxy-headers, which trusts X-Forwarded-Proto only
            # from these addresses (loopback by default). Behind a TLS ingress the scheme must
            # come through, or the dashboard's login cookie is not marked Secure. The Service is
            # cluster-internal: narrow this to the ingress's pod range if other pods are not trusted.
            - name: FORWARDED_ALLOW_IPS
              value: "*"
          ports:
            - name: http
              containerPort: 8000
          # Ready only while Redis and storage answer, so a Service never routes to a pod that
          # would fail every request; alive as long as the process serves HTTP at all.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          lifecycle:
            # Let the endpoint removal reach every node before uvicorn stops accepting.
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
            limits:
              memory: 1Gi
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
