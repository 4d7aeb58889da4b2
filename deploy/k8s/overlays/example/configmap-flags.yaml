# Refuse sooner: at ~50 requests/s per replica (tiny, docs/BENCHMARKS.md)
# 64 queued requests already wait ~1.3 s; beyond that a client gets
# RESOURCE_EXHAUSTED at once and retries on another replica.
- op: replace
  path: /data/GCVLA_MAX_QUEUE_SIZE
  value: "64"
