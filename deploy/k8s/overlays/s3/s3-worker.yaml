# The shared results volume becomes a small scratch folder; S3 options come from the Secret.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hiviz-worker
spec:
  template:
    spec:
      containers:
        - name: worker
          env:
            - name: HIVIZ_STORAGE_OPTIONS
              valueFrom:
                secretKeyRef:
                  name: hiviz-s3
                  key: storage-options
      volumes:
        - name: results
          persistentVolumeClaim: null
          emptyDir:
            sizeLimit: 1Gi
