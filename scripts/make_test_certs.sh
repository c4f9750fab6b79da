#!/usr/bin/env bash
# Make TEST certificates for the TLS/mTLS examples (config/security/*tls*.json5) and
# tests/security.rs: a test CA, a router certificate for 127.0.0.1 and localhost, and one
# client certificate per role (common name plant, diagnoser, operator, observer: the
# names an mTLS access-control subject can match with `cert_common_names`).
#
#   scripts/make_test_certs.sh [OUT_DIR]      (default: target/test-certs)
#
# Writes OUT_DIR/{ca,router,plant,diagnoser,operator,observer}.{pem,key}; keys are EC
# P-256 in PKCS#8, valid 30 days. Test material only: never commit it (target/ is not
# versioned) and never use it outside tests. Needs openssl (Debian: apt-get install
# openssl). Exits 0 with the files, non-zero with the reason on stderr.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:-$root/target/test-certs}"
days=30

command -v openssl >/dev/null 2>&1 || {
    echo "make_test_certs: openssl not found (apt-get install openssl)" >&2
    exit 2
}
mkdir -p "$out"
chmod 700 "$out"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; chmod 600 "$1"; }

# The CA.
key "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" \
    -subj "/CN=markov-fdi test CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"

# sign NAME CN EXTENSIONS: a leaf certificate signed by the CA.
sign() {
    local name="$1" cn="$2" ext="$3"
    key "$out/$name.key"
    openssl req -new -key "$out/$name.key" -subj "/CN=$cn" -out "$tmp/$name.csr"
    printf '%s\n' "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature" "$ext" > "$tmp/$name.ext"
    openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -CAserial "$tmp/ca.srl" -sha256 -days "$days" \
        -extfile "$tmp/$name.ext" -out "$out/$name.pem" 2>/dev/null
}

sign router localhost "extendedKeyUsage=serverAuth
subjectAltName=DNS:localhost,IP:127.0.0.1"
for role in plant diagnoser operator observer; do
    sign "$role" "$role" "extendedKeyUsage=clientAuth"
done

for name in router plant diagnoser operator observer; do
    openssl verify -CAfile "$out/ca.pem" "$out/$name.pem" >/dev/null
done
echo "test certificates in $out"
