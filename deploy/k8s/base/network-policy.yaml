# Only the farm's own pods (and KEDA, for the queue-length triggers) reach Redis.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: hiviz-redis
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: hiviz-redis
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: hiviz
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: keda
      ports:
        - port: 6379
          protocol: TCP
