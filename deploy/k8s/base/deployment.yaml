# WARNING: plaintext gRPC without bearer tokens, for a closed network only
# (kustomization.yaml says why; overlays/example adds TLS and tokens).
# gcvla_server replicas. Stateless: each response carries the EpisodeState
# the client sends back, so any replica serves any step, provided every
# replica holds the same state keys (the gcvla-state-keys Secret).
#
# Flags: the tuning ones come from the gcvla-serve-flags ConfigMap
# (configmap.yaml) as $(KEY) references; addresses and file paths are
# written out here, next to the ports, probes and mounts they must match
# (tests/deploy/test_manifests.py checks that they do).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
    app.kubernetes.io/component: policy-server
  annotations:
    gcvla.dev/transport-security: "none: plaintext, no tokens; closed network only"
spec:
  # No `replicas`: hpa.yaml owns the count (a value here would reset it on
  # every apply).
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: gcvla-serve
      app.kubernetes.io/component: policy-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: gcvla-serve
        app.kubernetes.io/component: policy-server
    spec:
      automountServiceAccountToken: false
      # No per-Service environment variables (GCVLA_SERVE_PORT=tcp://...):
      # only the ConfigMap's keys are in the environment.
      enableServiceLinks: false
      # preStop sleep (5 s) + --grace_period_s (20 s) + margin.
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Secret files are group-owned by this gid (mode 0440 below), so the
        # server reads them and --state_key_file is not world-readable.
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: gcvla-serve
              app.kubernetes.io/component: policy-server
      containers:
        - name: gcvla-server
          image: gcvla-serve:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["/usr/local/bin/gcvla_server"]
          args:
            - --listen=0.0.0.0:50051
            - --metrics_address=0.0.0.0:9464
            - --state_key_file=/etc/gcvla/state-keys/state_keys.txt
            - --model_dir=$(GCVLA_MODEL_DIR)
            - --device=$(GCVLA_DEVICE)
            - --num_workers=$(GCVLA_NUM_WORKERS)
            - --intra_op_threads=$(GCVLA_INTRA_OP_THREADS)
            - --max_batch_size=$(GCVLA_MAX_BATCH_SIZE)
            - --batching=$(GCVLA_BATCHING)
            - --max_queue_delay_us=$(GCVLA_MAX_QUEUE_DELAY_US)
            - --max_queue_size=$(GCVLA_MAX_QUEUE_SIZE)
            - --max_concurrent_decodes=$(GCVLA_MAX_CONCURRENT_DECODES)
            - --max_message_bytes=$(GCVLA_MAX_MESSAGE_BYTES)
            - --max_concurrent_streams=$(GCVLA_MAX_CONCURRENT_STREAMS)
            - --max_connection_idle_s=$(GCVLA_MAX_CONNECTION_IDLE_S)
            - --max_connection_age_s=$(GCVLA_MAX_CONNECTION_AGE_S)
            - --grace_period_s=$(GCVLA_GRACE_PERIOD_S)
            - --access_log=$(GCVLA_ACCESS_LOG)
            - --keep_freed_memory=$(GCVLA_KEEP_FREED_MEMORY)
          envFrom:
            - configMapRef:
                name: gcvla-serve-flags
          env:
            # The server runs OpenBLAS on one thread whatever this says
            # (models/compute_threads.h); 1 here also stops OpenBLAS from
            # starting an idle thread per node core at load.
            - name: OPENBLAS_NUM_THREADS
              value: "1"
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9464
              protocol: TCP
          # Model load + warm-up: the gRPC port opens after the package has
          # loaded and health turns SERVING after the warm-up batch; allow
          # 10 minutes (a large package on a slow volume).
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 120
          # Native gRPC probe (grpc.health.v1, Kubernetes >= 1.24): SERVING
          # once warmed up, NOT_SERVING while draining. It connects in
          # plaintext and presents no client certificate; with TLS use
          # httpGet /readyz on the metrics port, which answers the same
          # (overlays/example does).
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # 200 while the process lives; the side port has its own event
          # loop (libmicrohttpd), so neither a busy model nor slow clients
          # fail it.
          livenessProbe:
            httpGet:
              path: /healthz
              port: metrics
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Keep serving while endpoints and client resolvers drop this
            # pod; SIGTERM then drains (--grace_period_s).
            preStop:
              exec:
                command: ["/bin/sleep", "5"]
          # requests = limits: Guaranteed QoS, and with the static CPU
          # manager an exclusive core. The tiny model's resident size is
          # ~336 MiB after warm-up and 20 streamed steps on the host;
          # a larger package needs more.
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "1"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: state-keys
              mountPath: /etc/gcvla/state-keys
              readOnly: true
      volumes:
        - name: state-keys
          secret:
            secretName: gcvla-state-keys
            defaultMode: 0440
            items:
              - key: state_keys.txt
                path: state_keys.txt
