# gcvla_server's tuning flags, one key per flag: deployment.yaml passes each
# as `--flag=$(KEY)`. Addresses, ports and Secret paths are not here: they
# stay in deployment.yaml next to the probes and mounts they must agree with.
# A change takes effect on the next rollout (`kubectl rollout restart
# deployment/gcvla-serve`): the server reads its flags once.
apiVersion: v1
kind: ConfigMap
metadata:
  name: gcvla-serve-flags
  labels:
    app.kubernetes.io/name: gcvla-serve
data:
  # The package baked into the image (deploy/docker/build.sh). A real model:
  # mount its package directory and point this at it.
  GCVLA_MODEL_DIR: /opt/gcvla/models/tiny
  GCVLA_DEVICE: cpu
  # One model worker with one libtorch thread per replica, as the CPU limit
  # in deployment.yaml (1 core). libtorch's default (0) sizes its pool from
  # the node's cores, not the container's limit.
  GCVLA_NUM_WORKERS: "1"
  GCVLA_INTRA_OP_THREADS: "1"
  GCVLA_MAX_BATCH_SIZE: "16"
  # eager: an idle worker runs what is queued at once, and requests that
  # arrive while it is busy form the next batch. fixed_delay: a batch waits
  # up to GCVLA_MAX_QUEUE_DELAY_US to fill (that key is used only then).
  GCVLA_BATCHING: eager
  GCVLA_MAX_QUEUE_DELAY_US: "2000"
  GCVLA_MAX_QUEUE_SIZE: "256"
  GCVLA_MAX_CONCURRENT_DECODES: "4"
  GCVLA_MAX_MESSAGE_BYTES: "4194304"
  GCVLA_MAX_CONCURRENT_STREAMS: "64"
  GCVLA_MAX_CONNECTION_IDLE_S: "300"
  # Shorter than the default 3600 s, so clients reconnect, and spread onto
  # replicas the autoscaler added, within minutes.
  GCVLA_MAX_CONNECTION_AGE_S: "300"
  # Below terminationGracePeriodSeconds minus the preStop sleep.
  GCVLA_GRACE_PERIOD_S: "20"
  GCVLA_ACCESS_LOG: "false"
  GCVLA_KEEP_FREED_MEMORY: "true"
