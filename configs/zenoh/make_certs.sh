#!/bin/sh
# Make a test PKI for the TLS + mutual-auth Zenoh configs in this folder (docs/zenoh.md):
# a CA, a router certificate for 127.0.0.1 / localhost, and one client certificate per
# common name given (default: coaa-app coaa-sensor coaa-ground). Keys are unencrypted
# PKCS#8 PEM. Never commit the output: it contains private keys.
#
#   sh configs/zenoh/make_certs.sh DIR [CLIENT_CN ...]
#
# DIR/ca.pem, DIR/ca.key, DIR/router.pem, DIR/router.key, DIR/<cn>.pem, DIR/<cn>.key.
set -eu
if [ $# -lt 1 ]; then
    echo "usage: $0 DIR [CLIENT_CN ...]" >&2
    exit 2
fi
dir=$1
shift
[ $# -gt 0 ] || set -- coaa-app coaa-sensor coaa-ground
mkdir -p "$dir"
cd "$dir"
umask 077
days=30
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
    -subj "/CN=coaa-test-ca" -keyout ca.key -out ca.pem \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
leaf() {  # leaf NAME CN EXTFILE
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
        -keyout "$1.key" -out "$1.csr" 2>/dev/null
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
        -extfile "$3" -out "$1.pem" 2>/dev/null
    rm -f "$1.csr"
}
cat > router.ext <<EXT
basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=IP:127.0.0.1,IP:::1,DNS:localhost
EXT
leaf router coaa-router router.ext
cat > client.ext <<EXT
basicConstraints=CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth
EXT
for cn in "$@"; do
    leaf "$cn" "$cn" client.ext
done
rm -f router.ext client.ext ca.srl
