# EXAMPLE ONLY - NOT IN kustomization.yaml, NOT FOR `kubectl apply` AS IS.
# The three Secrets the example overlay mounts, with their key names. Every
# value below is a placeholder that gcvla_server refuses at start-up (not
# hex, not PEM, a token with characters tokens cannot have), so applying
# this file unchanged fails loudly instead of running with known secrets.
# Make the real ones from files (docs/DEPLOY.md, docs/SECURITY.md):
#   kubectl -n gcvla create secret generic gcvla-state-keys --from-file=state_keys.txt
#   kubectl -n gcvla create secret tls gcvla-tls --cert=pki/server.pem --key=pki/server.key
#   kubectl -n gcvla create secret generic gcvla-tokens --from-file=tokens.txt
apiVersion: v1
kind: Secret
metadata:
  name: gcvla-state-keys
  namespace: gcvla
type: Opaque
stringData:
  # One hex key per line (openssl rand -hex 32); the first signs, all verify.
  state_keys.txt: |
    REPLACE-ME: one line of `openssl rand -hex 32` output
---
apiVersion: v1
kind: Secret
metadata:
  name: gcvla-tls
  namespace: gcvla
type: kubernetes.io/tls
stringData:
  # The server certificate's subjectAltName must list the names clients
  # dial (gcvla-serve.gcvla.svc, gcvla-serve-headless.gcvla.svc, ...).
  tls.crt: |
    REPLACE-ME: PEM server certificate chain
  tls.key: |
    REPLACE-ME: PEM unencrypted private key of tls.crt
---
apiVersion: v1
kind: Secret
metadata:
  name: gcvla-tokens
  namespace: gcvla
type: Opaque
stringData:
  # `<token> <role>[,<role>...] [tenant=NAME] [weight=W]` per line, roles
  # client, priority, admin (docs/SECURITY.md "Tokens and roles").
  tokens.txt: |
    <REPLACE-ME: openssl rand -hex 32> client
