#!/usr/bin/env bash
# Make a throw-away test CA and the certificates of a fincoop swarm, for mutual TLS (mTLS).
#
#   deploy/make-test-ca.sh [OUT_DIR] [N_ROBOTS] [ROUTER_NAME...]
#
# OUT_DIR (default ./certs) receives:
#   ca.crt ca.key                 the CA (keep ca.key off the robots)
#   router.crt router.key         server + client cert of the site router(s); SAN = localhost,
#                                 127.0.0.1 and every ROUTER_NAME (host name or IP address)
#   robot<i>.crt robot<i>.key     one client cert per robot, CN = robot<i>, i = 0..N_ROBOTS-1
#   clock.crt monitor.crt world.crt injector.crt (+ .key)  client certs of the clock, monitor,
#                                 world and fault-injector roles
# A Zenoh ACL can match these with `cert_common_names` (deploy/acl/, docs/deploy.md).
# Keys are EC P-256 in PKCS#8; certificates are valid for 825 days. Test use only: a real
# deployment keeps its CA key offline and rotates certificates.
set -euo pipefail

out=${1:-certs}
n=${2:-5}
shift $(( $# >= 2 ? 2 : $# ))
routers=("$@")

command -v openssl >/dev/null || { echo "make-test-ca.sh: openssl is not installed" >&2; exit 2; }
[[ $n =~ ^[0-9]+$ ]] && (( n >= 1 && n <= 100000 )) || { echo "make-test-ca.sh: N_ROBOTS must be 1..100000, got '$n'" >&2; exit 2; }
mkdir -p "$out"
umask 077
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
days=825

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# the CA
key "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days $((days + 30)) -subj "/O=fincoop test/CN=fincoop test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -out "$out/ca.crt" 2>/dev/null

# sign NAME CN EXTFILE: a key and a CA-signed certificate
sign() {
  local name=$1 cn=$2 ext=$3
  key "$out/$name.key"
  openssl req -new -key "$out/$name.key" -subj "/O=fincoop test/CN=$cn" -out "$tmp/$name.csr" 2>/dev/null
  openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.crt" -CAkey "$out/ca.key" -CAcreateserial \
    -CAserial "$tmp/ca.srl" -days $days -sha256 -extfile "$ext" -out "$out/$name.crt" 2>/dev/null
}

# the router: a TLS server for clients, and a client of other sites' routers
san="DNS:localhost,IP:127.0.0.1"
for r in "${routers[@]}"; do
  if [[ $r =~ ^[0-9.]+$ || $r == *:* ]]; then san+=",IP:$r"; else san+=",DNS:$r"; fi
done
printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' \
  "$san" > "$tmp/router.ext"
sign router router "$tmp/router.ext"

# clients: robots, clock, monitor, world, injector (CN = the name an ACL matches)
printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth\n' > "$tmp/client.ext"
for ((i = 0; i < n; i++)); do sign "robot$i" "robot$i" "$tmp/client.ext"; done
sign clock clock "$tmp/client.ext"
sign monitor monitor "$tmp/client.ext"
sign world world "$tmp/client.ext"
sign injector injector "$tmp/client.ext"

chmod 644 "$out"/*.crt
for c in "$out"/router.crt "$out"/robot*.crt "$out"/clock.crt "$out"/monitor.crt "$out"/world.crt "$out"/injector.crt; do
  openssl verify -CAfile "$out/ca.crt" "$c" >/dev/null
done
echo "test CA and $((n + 5)) certificates in $out (router SAN: $san)"
