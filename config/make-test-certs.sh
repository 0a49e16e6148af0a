#!/usr/bin/env bash
# Makes a test certificate authority and, signed by it, a certificate for a Zenoh router and one
# for each host that connects to it (daemons, robots, operators), for TLS with mutual
# authentication: the router accepts only hosts with a certificate from this CA, and each host
# accepts only a router with one. Beside each host's certificate goes its Zenoh JSON5 file.
#
#   config/make-test-certs.sh OUT ROUTER_ADDRESS[,ADDRESS...] HOST [HOST...]
#
# ROUTER_ADDRESS is what the hosts put in their endpoint `tls/<address>:<port>` (an IP address or
# a DNS name: the certificate must name it, and each host checks that it does). It writes
#   OUT/ca.pem, OUT/ca-key.pem                 the CA (keep ca-key.pem off the hosts)
#   OUT/router/{ca,cert,key}.pem, zenoh.json5  for `ergodic router --zenoh-config` (or zenohd)
#   OUT/HOST/{ca,cert,key}.pem, zenoh.json5    for ergodicd's `[zenoh] config_file`, or a
#                                              client command's `--zenoh-config`
# Copy OUT/router to the router's host and OUT/HOST to each host. A test CA: for a lab's own
# network, not for a public one. Keys are EC P-256, valid for 365 days.
set -euo pipefail
if [ $# -lt 3 ]; then
    sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
out=$1
router=$2
shift 2
command -v openssl >/dev/null || { echo "openssl is needed (apt-get install openssl)" >&2; exit 1; }
for h in "$@"; do
    case $h in
        router|*/*|.*|"") echo "host name \"$h\" cannot be a directory name here" >&2; exit 2 ;;
    esac
done
mkdir -p "$out"
days=365
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
    -subj "/CN=ergodic test CA" -keyout "$out/ca-key.pem" -out "$out/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null

san=""
IFS=, read -ra addrs <<<"$router"
for a in "${addrs[@]}"; do
    if [[ $a =~ ^[0-9.]+$ || $a == *:* ]]; then san+="IP:$a,"; else san+="DNS:$a,"; fi
done
san=${san%,}

# sign NAME DIR USAGE [SAN]
sign() {
    local name=$1 dir=$2 usage=$3 alt=${4:-}
    mkdir -p "$dir"
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$name" \
        -keyout "$dir/key.pem" -out "$dir/req.csr" 2>/dev/null
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$usage"
        if [ -n "$alt" ]; then echo "subjectAltName=$alt"; fi
    } >"$dir/ext.cnf"
    openssl x509 -req -in "$dir/req.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" \
        -CAcreateserial -days "$days" -extfile "$dir/ext.cnf" -out "$dir/cert.pem" 2>/dev/null
    rm -f "$dir/req.csr" "$dir/ext.cnf"
    cp "$out/ca.pem" "$dir/ca.pem"
    chmod 600 "$dir/key.pem"
}

sign router "$out/router" serverAuth "$san"
cat >"$out/router/zenoh.json5" <<JSON
// The router's TLS: its certificate for ${router}, and only hosts with a certificate from the
// same CA may connect (enable_mtls). Listen on quic/<address>:<port> (or tls/, see the README).
{
  transport: {
    link: {
      // Hosts take the router for gone 3 s after they last heard from it (Zenoh's default is
      // 10 s): a restarted router is found that much sooner.
      tx: { lease: 3000 },
      tls: {
        root_ca_certificate: "ca.pem",
        listen_certificate: "cert.pem",
        listen_private_key: "key.pem",
        enable_mtls: true,
      },
    },
  },
}
JSON

for h in "$@"; do
    sign "$h" "$out/$h" clientAuth
    cat >"$out/$h/zenoh.json5" <<JSON
// Host ${h}: a client of the router, over TLS with its own certificate; it accepts only a
// router whose certificate is from the same CA and names the address it connects to.
{
  mode: "client",
  transport: {
    link: {
      // The router takes this host for gone 3 s after it last heard from it (Zenoh's default
      // is 10 s): a daemon killed on this host lets go of its sessions and node name that soon.
      tx: { lease: 3000 },
      tls: {
        root_ca_certificate: "ca.pem",
        connect_certificate: "cert.pem",
        connect_private_key: "key.pem",
        enable_mtls: true,
      },
    },
  },
}
JSON
done
rm -f "$out/ca.srl"
echo "CA, router ($router) and $# hosts ($*) in $out"
