# Farm settings shared by the API and the workers (HIVIZ_* fields of worker/settings.py).
# HIVIZ_REDIS_URL is set in each Deployment: it carries the password from the Secret.
apiVersion: v1
kind: ConfigMap
metadata:
  name: hiviz-config
data:
  HIVIZ_STORAGE_URL: file:///data
  HIVIZ_CACHE_DIR: /cache
  # Under the worker's cache volume (an emptyDir of 20Gi, worker.yaml): past its sizeLimit the
  # kubelet evicts the pod. 16 GiB, with room for the pack being fetched.
  HIVIZ_CACHE_MAX_BYTES: "17179869184"
  # The longest a task may run; the worker Deployment's terminationGracePeriodSeconds is above it.
  HIVIZ_TASK_TIMEOUT: "1800"
  # Per-task memory cap of a work horse, under the worker container's memory limit, so a task
  # past it fails with that reason instead of the kernel killing the whole worker.
  HIVIZ_TASK_MEMORY_MB: "2048"
  # `auto` windows are cut for at least this many workers: the autoscaler's ceiling
  # (worker-autoscaling.yaml, maxReplicaCount). Cut for the one worker up when a job arrives,
  # a job would make too few tasks for the workers that scale in to share.
  HIVIZ_PLAN_WORKERS: "32"
