#!/bin/sh
# Certificates for formup's TLS Zenoh configs (router-tls.json5, swarm-tls.json5,
# dashboard-tls.json5): one CA, the router's certificate (its host names in subjectAltName) and
# one client certificate per role, whose common name the router's access control matches:
# formup-swarm (the coordinator and the agents) and formup-dashboard.
#   sh configs/zenoh/make-certs.sh DIR [ROUTER_HOST...]     (default DIR certs, host localhost)
# Keep DIR/ca-key.pem offline; give each host only the CA certificate and its own key pair.
set -eu
dir=${1:-certs}
[ $# -gt 0 ] && shift
hosts=${*:-localhost}
mkdir -p "$dir"
cd "$dir"
days=825
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
  -keyout ca-key.pem -out ca.pem -subj "/CN=formup-ca" 2>/dev/null
san=""
for h in $hosts; do
  case $h in
    *[!0-9.]*) san="${san:+$san,}DNS:$h" ;;
    *) san="${san:+$san,}IP:$h" ;;
  esac
done
issue() {  # name common-name extensions
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -keyout "$1-key.pem" \
    -out "$1.csr" -subj "/CN=$2" 2>/dev/null
  printf '%s\n' "$3" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" \
    -out "$1-cert.pem" -extfile "$1.ext" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
issue router formup-router "subjectAltName=$san
extendedKeyUsage=serverAuth"
issue swarm formup-swarm "extendedKeyUsage=clientAuth"
issue dashboard formup-dashboard "extendedKeyUsage=clientAuth"
chmod 600 ./*-key.pem
echo "certificates in $dir: ca.pem, router-*.pem ($san), swarm-*.pem, dashboard-*.pem"
