#!/usr/bin/env bash
# Makes a private certificate authority and certificates for a teleoperation deployment:
# the router (server name given as the first argument, default "localhost"), the slave and
# the master (client certificates for mutual TLS; their common names are what zenoh's access
# control rules match). Writes into the folder given as the second argument (default: the
# folder of this script). Existing files are never overwritten.
#
#   deploy/certs/make-certs.sh router.example.org /etc/teleop/certs
set -euo pipefail
name="${1:-localhost}"
out="${2:-$(dirname "$0")}"
days="${TELEOP_CERT_DAYS:-825}"
mkdir -p "$out"
cd "$out"
for f in ca.pem ca-key.pem router.pem router-key.pem slave.pem slave-key.pem master.pem master-key.pem; do
  if [ -e "$f" ]; then
    echo "make-certs: $out/$f exists; refusing to overwrite (move it away first)" >&2
    exit 1
  fi
done
umask 077
openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -subj "/CN=teleop-ca" \
  -keyout ca-key.pem -out ca.pem -addext "basicConstraints=critical,CA:TRUE" \
  -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
issue() { # issue NAME CN SAN EXTKEYUSAGE
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$2" -keyout "$1-key.pem" -out "$1.csr" 2>/dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=%s\nbasicConstraints=CA:FALSE\n' "$3" "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
case "$name" in
  *[!0-9.]*) san="DNS:$name" ;;
  *) san="IP:$name" ;;
esac
issue router "$name" "$san,DNS:localhost,IP:127.0.0.1" "serverAuth,clientAuth"
issue slave teleop-slave "DNS:teleop-slave" "clientAuth,serverAuth"
issue master teleop-master "DNS:teleop-master" "clientAuth,serverAuth"
rm -f ca.srl
chmod 644 ca.pem router.pem slave.pem master.pem
echo "make-certs: wrote CA, router ($name), slave and master certificates to $out"
