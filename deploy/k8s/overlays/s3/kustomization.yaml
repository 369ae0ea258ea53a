# Results in an S3 bucket (AWS, MinIO, Ceph RGW, ...) instead of a shared volume: workers on any
# node, no ReadWriteMany storage class needed. Before applying, create the bucket and the Secret
# with the fsspec/s3fs options (credentials and, for a non-AWS store, the endpoint):
#   kubectl -n hiviz create secret generic hiviz-s3 --from-literal=storage-options=\
#     '{"key": "...", "secret": "...", "client_kwargs": {"endpoint_url": "https://s3.example"}}'
# and set the bucket below (or in a kustomization of your own on top of this one).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: storage-s3.yaml
  - path: s3-api.yaml
  - path: s3-worker.yaml
  - target:
      kind: PersistentVolumeClaim
      name: hiviz-results
    patch: |-
      $patch: delete
      apiVersion: v1
      kind: PersistentVolumeClaim
      metadata:
        name: hiviz-results
