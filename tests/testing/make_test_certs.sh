#!/bin/sh
# Writes a throw-away PKI for the TLS/mTLS tests into DIR (created if need
# be), valid for two days, P-256 keys (fast to generate):
#   ca.pem ca.key                 the CA both server and client certs chain to
#   server.pem server.key         CN=localhost, SAN IP:127.0.0.1, DNS:localhost
#   client.pem client.key         a client certificate from the same CA
#   other_ca.pem other_ca.key     an unrelated CA (the "wrong CA")
#   other_client.pem other_client.key  a client certificate from other_ca
# docs/SECURITY.md shows the same commands for a real deployment.
set -eu
dir=${1:?usage: make_test_certs.sh DIR}
mkdir -p "$dir"
cd "$dir"
newkey="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"

make_ca() {  # name, common name
  openssl req -x509 $newkey -keyout "$1.key" -out "$1.pem" -days 2 \
    -subj "/CN=$2" 2>/dev/null
}

sign() {  # name, ca, common name, extensions
  openssl req $newkey -keyout "$1.key" -out "$1.csr" -subj "/CN=$3" 2>/dev/null
  printf '%s\n' "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA "$2.pem" -CAkey "$2.key" -set_serial \
    "0x$(openssl rand -hex 8)" -days 2 -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}

make_ca ca "gcvla test CA"
make_ca other_ca "unrelated test CA"
sign server ca localhost \
  "subjectAltName=IP:127.0.0.1,DNS:localhost
extendedKeyUsage=serverAuth"
sign client ca "gcvla test client" "extendedKeyUsage=clientAuth"
sign other_client other_ca "unrelated test client" "extendedKeyUsage=clientAuth"
chmod 600 ./*.key
