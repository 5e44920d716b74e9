#!/usr/bin/env bash
# Certificates for the laptop link over TLS with client certificates (mTLS): a private CA, the robot's
# router certificate and one client certificate per laptop or operator. Needs openssl.
#
#   deploy/zenoh/make-certs.sh DIR [ROBOT_ADDRESS] [CLIENT_NAME...]
#
# DIR gets ca.pem (copy it everywhere), router.pem + router-key.pem (the robot's), and CLIENT.pem +
# CLIENT-key.pem for each client (default: one named "operator"). ROBOT_ADDRESS (default 192.168.4.1) goes
# into the router certificate's subject alternative names with localhost and 127.0.0.1. A client's common
# name is its identity in the access control profile (cert_common_names). Keys are P-256, valid 825 days.
set -euo pipefail
dir=${1:?usage: make-certs.sh DIR [ROBOT_ADDRESS] [CLIENT_NAME...]}
address=${2:-192.168.4.1}
shift $(( $# > 1 ? 2 : 1 ))
clients=("${@:-operator}")
days=825
mkdir -p "$dir"
cd "$dir"
umask 077
openssl ecparam -name prime256v1 -genkey -noout -out ca-key.pem
openssl req -x509 -new -key ca-key.pem -sha256 -days "$days" -subj "/CN=Magellan robot CA" -out ca.pem \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
issue() {  # name, extensions
  openssl ecparam -name prime256v1 -genkey -noout -out "$1-key.pem"
  openssl req -new -key "$1-key.pem" -subj "/CN=$1" -out "$1.csr"
  printf '%s\n' "$2" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" -sha256 \
    -extfile "$1.ext" -out "$1.pem"
  rm -f "$1.csr" "$1.ext"
}
issue router "subjectAltName=DNS:robot,DNS:localhost,IP:127.0.0.1,IP:$address
extendedKeyUsage=serverAuth,clientAuth
keyUsage=critical,digitalSignature"
for client in "${clients[@]}"; do
  issue "$client" "subjectAltName=DNS:$client
extendedKeyUsage=clientAuth
keyUsage=critical,digitalSignature"
done
chmod 644 ca.pem ./*.pem
chmod 600 ./*-key.pem
echo "wrote $(pwd): ca.pem, router.pem, ${clients[*]/%/.pem} (and their keys)"
