apiVersion: v1
kind: ConfigMap
metadata:
  name: hiviz-config
data:
  HIVIZ_STORAGE_URL: s3://hiviz-results/farm
