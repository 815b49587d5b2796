#!/usr/bin/env bash
# Makes a throwaway certificate authority and the certificates the TLS samples in
# this folder name, for tests and trials on one machine. Never deploy them: the
# CA key sits next to the certificates and every key is unencrypted.
#
#   make-test-certs.sh DIR     # e.g. config/zenoh/certs, where the samples look
#
# DIR gets ca.pem, and NAME.pem + NAME-key.pem for
#   edge      the edge's listener (CN edge, SAN localhost and 127.0.0.1)
#   station   the station's client certificate (CN station)
#   intruder  a client certificate from the same CA that the edge's access
#             control must refuse (CN intruder)
#
# Needs openssl (Debian and Ubuntu package: openssl).
set -euo pipefail

if [ $# -ne 1 ]; then
    echo "usage: $0 DIR" >&2
    exit 2
fi
if ! command -v openssl >/dev/null 2>&1; then
    echo "$0: openssl not found (Debian and Ubuntu: apt-get install openssl)" >&2
    exit 1
fi

dir=$1
days=30
mkdir -p "$dir"
cd "$dir"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# P-256 keys: rustls, which Zenoh's TLS link uses, verifies ECDSA P-256 natively.
key() {
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
    chmod 600 "$1"
}

key ca-key.pem
cat >"$work/ca.cnf" <<CNF
[req]
distinguished_name = dn
prompt = no
x509_extensions = ca
[dn]
CN = debris test CA
[ca]
basicConstraints = critical, CA:TRUE
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
CNF
openssl req -new -x509 -key ca-key.pem -config "$work/ca.cnf" -days "$days" -out ca.pem

# issue NAME EXTENDED-KEY-USAGE [SUBJECT-ALT-NAMES]
issue() {
    local name=$1 usage=$2 san=${3:-}
    key "$name-key.pem"
    openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$work/$name.csr"
    {
        echo "basicConstraints = critical, CA:FALSE"
        echo "keyUsage = critical, digitalSignature"
        echo "extendedKeyUsage = $usage"
        echo "authorityKeyIdentifier = keyid"
        if [ -n "$san" ]; then
            echo "subjectAltName = $san"
        fi
    } >"$work/$name.ext"
    openssl x509 -req -in "$work/$name.csr" -CA ca.pem -CAkey ca-key.pem \
        -set_serial "0x$(openssl rand -hex 16)" -days "$days" \
        -extfile "$work/$name.ext" -out "$name.pem" 2>/dev/null
}

issue edge serverAuth "DNS:localhost, IP:127.0.0.1"
issue station clientAuth
issue intruder clientAuth

echo "test certificates in $(pwd): ca.pem, edge, station, intruder"
