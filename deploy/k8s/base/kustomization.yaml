# hiviz on Kubernetes: Redis (StatefulSet), the API (Deployment + Service), workers (Deployment,
# autoscaled by KEDA on queued + running tasks). `kubectl apply -k deploy/k8s/base` after creating
# the one Secret it needs (no secret is defaulted):
#   kubectl create namespace hiviz
#   kubectl -n hiviz create secret generic hiviz-redis --from-literal=password="$(openssl rand -hex 24)"
# Results go to a ReadWriteMany volume (file://); overlays/s3 puts them in a bucket instead.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hiviz
labels:
  - pairs:
      app.kubernetes.io/part-of: hiviz
    includeTemplates: true
resources:
  - namespace.yaml
  - config.yaml
  - redis.yaml
  - results-volume.yaml
  - api.yaml
  - worker.yaml
  - worker-autoscaling.yaml
  - disruption-budgets.yaml
  - network-policy.yaml
images:
  - name: hiviz-api
    newTag: "0.1.0"
  - name: hiviz-worker
    newTag: "0.1.0"
