# TLS on the gRPC port and bearer tokens on PolicyService (docs/SECURITY.md),
# from two Secrets: gcvla-tls (type kubernetes.io/tls, as cert-manager
# writes it: tls.crt, tls.key) and gcvla-tokens (tokens.txt).
#
# Kubernetes' native gRPC probe connects in plaintext (and never presents a
# client certificate), so with TLS the startup and readiness probes move to
# GET /readyz on the metrics port: 200 exactly when grpc.health.v1 says
# SERVING (docs/METRICS.md). This works on every Kubernetes version.
#
# mTLS: also mount the client CA (e.g. the ca.crt of gcvla-tls) and add
# --tls_client_ca_file; the probes on the metrics port are unaffected.
- op: test
  path: /spec/template/spec/containers/0/name
  value: gcvla-server
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls_cert_file=/etc/gcvla/tls/tls.crt
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --tls_key_file=/etc/gcvla/tls/tls.key
- op: add
  path: /spec/template/spec/containers/0/args/-
  value: --auth_token_file=/etc/gcvla/tokens/tokens.txt
- op: add
  path: /spec/template/spec/containers/0/volumeMounts/-
  value:
    name: tls
    mountPath: /etc/gcvla/tls
    readOnly: true
- op: add
  path: /spec/template/spec/containers/0/volumeMounts/-
  value:
    name: tokens
    mountPath: /etc/gcvla/tokens
    readOnly: true
- op: add
  path: /spec/template/spec/volumes/-
  value:
    name: tls
    secret:
      secretName: gcvla-tls
      defaultMode: 0440
      items:
        - key: tls.crt
          path: tls.crt
        - key: tls.key
          path: tls.key
- op: add
  path: /spec/template/spec/volumes/-
  value:
    name: tokens
    secret:
      secretName: gcvla-tokens
      defaultMode: 0440
      items:
        - key: tokens.txt
          path: tokens.txt
- op: replace
  path: /spec/template/spec/containers/0/startupProbe
  value:
    httpGet:
      path: /readyz
      port: metrics
    periodSeconds: 5
    timeoutSeconds: 2
    failureThreshold: 120
- op: replace
  path: /spec/template/spec/containers/0/readinessProbe
  value:
    httpGet:
      path: /readyz
      port: metrics
    periodSeconds: 5
    timeoutSeconds: 2
    failureThreshold: 2
