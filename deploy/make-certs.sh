#!/usr/bin/env bash
# A small CA and one certificate per side for the mutual-TLS configs (deploy/master.toml, slave.toml).
#
#   deploy/make-certs.sh OUT_DIR MASTER_ADDRESS SLAVE_ADDRESS [DAYS]
#
# Writes OUT_DIR/ca.pem (and ca.key, which signs: keep it off both hosts), master.pem/.key with
# CN teleop-master, slave.pem/.key with CN teleop-slave. Each certificate names its host's
# address (an IP or a DNS name) in its subjectAltName, which the connecting side checks; the CNs
# are what the Zenoh access control of the TLS configs matches (zenoh.tls_peer_common_name).
# Keys are EC P-256, created with mode 0600. Needs openssl. Copy ca.pem and the side's own pair
# to /etc/teleop/tls/ on each host.
set -euo pipefail

usage() { echo "usage: $0 OUT_DIR MASTER_ADDRESS SLAVE_ADDRESS [DAYS]" >&2; exit 2; }
[[ $# -ge 3 && $# -le 4 ]] || usage
out=$1 master=$2 slave=$3 days=${4:-825}
[[ $days =~ ^[0-9]+$ ]] || { echo "make-certs.sh: error: DAYS must be a number, got '$days'" >&2; exit 2; }
command -v openssl >/dev/null || { echo "make-certs.sh: error: openssl not found" >&2; exit 2; }

san() {     # subjectAltName of an address: IP:… for IPv4/IPv6, DNS:… otherwise
    if [[ $1 =~ ^[0-9.]+$ || $1 == *:* ]]; then echo "IP:$1"; else echo "DNS:$1"; fi
}

mkdir -p "$out"
umask 077
ec=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
openssl req -x509 "${ec[@]}" -keyout "$out/ca.key" -out "$out/ca.pem" -days "$days" \
    -subj "/CN=teleop CA" -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
for side in master slave; do
    addr=$master
    [[ $side == slave ]] && addr=$slave
    openssl req "${ec[@]}" -keyout "$out/$side.key" -out "$out/$side.csr" \
        -subj "/CN=teleop-$side" 2>/dev/null
    printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\n' "$(san "$addr")" \
        >"$out/$side.ext"
    openssl x509 -req -in "$out/$side.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
        -CAcreateserial -out "$out/$side.pem" -days "$days" -extfile "$out/$side.ext" 2>/dev/null
    rm -f "$out/$side.csr" "$out/$side.ext"
done
chmod 644 "$out/ca.pem" "$out/master.pem" "$out/slave.pem"
echo "make-certs: CA and certificates for teleop-master ($(san "$master")) and teleop-slave ($(san "$slave")) in $out"
