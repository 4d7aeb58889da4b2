#!/usr/bin/env bash
# The image's HEALTHCHECK (installed as /usr/local/bin/gcvla-healthcheck):
# exits 0 when gcvla_server at ADDRESS (default 127.0.0.1:50051) answers
# grpc.health.v1.Health/Check with SERVING, 1 otherwise (still loading,
# warming up, draining, or gone).
#
#   gcvla-healthcheck [ADDRESS]
#
# A server with TLS needs the CA in GCVLA_HEALTH_TLS_CA_FILE (and its
# certificate must name the address dialled: SAN IP:127.0.0.1, or set
# ADDRESS to localhost:50051 with SAN DNS:localhost); with mTLS also
# GCVLA_HEALTH_TLS_CERT_FILE and GCVLA_HEALTH_TLS_KEY_FILE. Health itself
# needs no bearer token (docs/SECURITY.md).
#
# gcvla_client --wait_for_serving_ms checks health and then asks
# GetModelInfo, which needs a token on a server with --auth_token_file: a
# refusal for credentials (UNAUTHENTICATED, PERMISSION_DENIED) therefore
# comes after SERVING and counts as healthy. GCVLA_HEALTH_AUTH_TOKEN_FILE,
# when set, is sent instead.
set -u
address=${1:-127.0.0.1:50051}
args=(--address "$address" --wait_for_serving_ms 2000 --timeout_ms 2000 --info)
[ -n "${GCVLA_HEALTH_TLS_CA_FILE:-}" ] && args+=(--tls_ca_file "$GCVLA_HEALTH_TLS_CA_FILE")
[ -n "${GCVLA_HEALTH_TLS_CERT_FILE:-}" ] && args+=(--tls_cert_file "$GCVLA_HEALTH_TLS_CERT_FILE")
[ -n "${GCVLA_HEALTH_TLS_KEY_FILE:-}" ] && args+=(--tls_key_file "$GCVLA_HEALTH_TLS_KEY_FILE")
[ -n "${GCVLA_HEALTH_AUTH_TOKEN_FILE:-}" ] && args+=(--auth_token_file "$GCVLA_HEALTH_AUTH_TOKEN_FILE")

client=$(dirname "$0")/gcvla_client
[ -x "$client" ] || client=gcvla_client
if errors=$("$client" "${args[@]}" 2>&1 > /dev/null); then
  exit 0
fi
case $errors in
  *UNAUTHENTICATED*|*PERMISSION_DENIED*) exit 0 ;;
esac
echo "gcvla-healthcheck: $address: $errors" >&2
exit 1
