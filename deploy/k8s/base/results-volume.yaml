# Results for file:// storage: the API serves what the workers write, so the volume must be
# mountable by many pods on many nodes (NFS, CephFS, EFS, Filestore, ...).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hiviz-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 200Gi
