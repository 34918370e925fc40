#!/usr/bin/env bash
# Run teleop master and slave as if on two hosts: two network namespaces joined by a veth pair
# (10.77.0.1/30 master, 10.77.0.2/30 slave), each with its own host name, the deploy configs
# (link.shared_clock = false, scouting off, master listening on its address, slave connecting)
# over mutual TLS with their access control, on a CA and certificates made for this run by
# deploy/make-certs.sh.
# Both share this kernel, so CLOCK_MONOTONIC and the boot id are the same on both "hosts".
#
#   sudo deploy/netns-pair.sh [-d DURATION_S] [-o OUT_DIR] [-p PORT] [--plain] [--set KEY=VALUE ...]
#
# --plain runs the plain-TCP variant instead (deploy/*-plain-tcp.toml, a lab without strangers).
#
# The namespaces and the veth pair are removed on every exit path (trap EXIT); each process runs
# under `timeout`. TELEOP may name the teleop command (default: the repository's .venv, else PATH).
set -euo pipefail

usage() {
    cat <<EOF
usage: $0 [-d DURATION_S] [-o OUT_DIR] [-p PORT] [--plain] [-m MASTER.toml] [-s SLAVE.toml] [--set KEY=VALUE ...]
  -d, --duration S   experiment time of the run (default 6)
  -o, --out DIR      logs, summaries and stderr of both processes (default out/netns)
  -p, --port N       TCP port the master listens on (default 7447)
  -t, --tls          mutual TLS with a CA and certificates made for this run (deploy/make-certs.sh):
                     the default
      --plain        plain TCP: deploy/master-plain-tcp.toml and slave-plain-tcp.toml (unless -m/-s)
  -m, --master FILE  master config (default deploy/master.toml, with --plain master-plain-tcp.toml)
  -s, --slave FILE   slave config (default deploy/slave.toml, with --plain slave-plain-tcp.toml)
      --set K=V      passed to both processes, after this script's own settings (repeatable)
EOF
}

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(dirname "$here")
duration=6
out=out/netns
port=7447
master_conf=
slave_conf=
tls=1
sets=()
while (($#)); do
    case $1 in
        -d|--duration) duration=${2:?}; shift 2 ;;
        -o|--out) out=${2:?}; shift 2 ;;
        -p|--port) port=${2:?}; shift 2 ;;
        -t|--tls) tls=1; shift ;;
        --plain) tls=0; shift ;;
        -m|--master) master_conf=${2:?}; shift 2 ;;
        -s|--slave) slave_conf=${2:?}; shift 2 ;;
        --set) sets+=(--set "${2:?}"); shift 2 ;;
        --set=*) sets+=(--set "${1#--set=}"); shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "netns-pair.sh: error: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done

variant=
((tls)) || variant=-plain-tcp
master_conf=${master_conf:-$here/master$variant.toml}
slave_conf=${slave_conf:-$here/slave$variant.toml}

if [[ $(id -u) -ne 0 ]]; then
    echo "netns-pair.sh: error: must run as root to create network namespaces (try: sudo $0 ...)" >&2
    exit 2
fi
for tool in ip timeout unshare; do
    command -v "$tool" >/dev/null || { echo "netns-pair.sh: error: '$tool' not found" >&2; exit 2; }
done
if [[ ! $duration =~ ^[0-9]+([.][0-9]+)?$ ]] || [[ ! $port =~ ^[0-9]+$ ]]; then
    echo "netns-pair.sh: error: duration '$duration' and port '$port' must be numbers" >&2
    exit 2
fi
if [[ -n ${TELEOP:-} ]]; then
    read -r -a teleop <<<"$TELEOP"
elif [[ -x $repo/.venv/bin/teleop ]]; then
    teleop=("$repo/.venv/bin/teleop")
elif command -v teleop >/dev/null; then
    teleop=(teleop)
else
    echo "netns-pair.sh: error: no teleop command (install the package, or set TELEOP)" >&2
    exit 2
fi

tag=$$
ns_m=teleop-m-$tag
ns_s=teleop-s-$tag
veth_m=tlm$tag              # interface names: at most 15 characters
veth_s=tls$tag
addr_m=10.77.0.1
addr_s=10.77.0.2
wait_peer_s=15
budget_s=$(( ${duration%.*} + wait_peer_s + 20 ))   # per process, then SIGTERM (SIGKILL 5 s later)
pids=()

cleanup() {
    local rc=$?
    for pid in "${pids[@]}"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        wait "$pid" 2>/dev/null || true
    done
    ip netns del "$ns_m" 2>/dev/null || true
    ip netns del "$ns_s" 2>/dev/null || true
    ip link del "$veth_m" 2>/dev/null || true
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

mkdir -p "$out"
out=$(cd "$out" && pwd)

# both sides share a fresh link key for this run (the configs name /etc/teleop/link.key);
# a --set link.key_file=... given to this script comes later and wins
"${teleop[@]}" keygen --out "$out/link.key" --force 2>/dev/null
sets=(--set "link.key_file=\"$out/link.key\"" "${sets[@]}")
proto=tcp
tls_m=()
tls_s=()
if ((tls)); then
    proto=tls
    bash "$here/make-certs.sh" "$out/tls" "$addr_m" "$addr_s" 2 >/dev/null
    tls_args() {    # the TLS files of side $1
        echo "zenoh.tls_root_ca=\"$out/tls/ca.pem\""
        echo "zenoh.tls_cert=\"$out/tls/$1.pem\""
        echo "zenoh.tls_key=\"$out/tls/$1.key\""
    }
    while read -r kv; do tls_m+=(--set "$kv"); done < <(tls_args master)
    while read -r kv; do tls_s+=(--set "$kv"); done < <(tls_args slave)
fi

ip netns add "$ns_m"
ip netns add "$ns_s"
ip link add "$veth_m" netns "$ns_m" type veth peer name "$veth_s" netns "$ns_s"
ip -n "$ns_m" addr add "$addr_m/30" dev "$veth_m"
ip -n "$ns_s" addr add "$addr_s/30" dev "$veth_s"
for ns in "$ns_m" "$ns_s"; do
    ip -n "$ns" link set lo up
done
ip -n "$ns_m" link set "$veth_m" up
ip -n "$ns_s" link set "$veth_s" up

# run ROLE NAMESPACE CONFIG ENDPOINT_SETTING [ARG ...]: one side in its namespace with its own
# host name; the ARGs go before the user's --set
run() {
    local role=$1 ns=$2 conf=$3 endpoint=$4
    shift 4
    ip netns exec "$ns" unshare --uts \
        sh -c 'hostname "$0" && exec "$@"' "$ns" \
        timeout --kill-after=5 "$budget_s" "${teleop[@]}" "$role" --config "$conf" \
        --set "$endpoint" --set "runtime.duration_s=$duration" \
        --set "runtime.wait_for_peer_s=$wait_peer_s" --set "runtime.log_dir=$out" \
        "$@" "${sets[@]}" --log "$out/$role.mcap" --summary "$out/$role-summary.json" \
        </dev/null >"$out/$role.stderr.txt" 2>&1 &
    pids+=($!)
}

echo "netns-pair: master in $ns_m ($addr_m, listening on $proto/$addr_m:$port), slave in $ns_s ($addr_s)"
run master "$ns_m" "$master_conf" "zenoh.listen=[\"$proto/$addr_m:$port\"]" "${tls_m[@]}"
run slave "$ns_s" "$slave_conf" "zenoh.connect=[\"$proto/$addr_m:$port\"]" "${tls_s[@]}"

rc_m=0
rc_s=0
wait "${pids[0]}" || rc_m=$?
wait "${pids[1]}" || rc_s=$?
pids=()

echo "netns-pair: master exit $rc_m, slave exit $rc_s"
echo "netns-pair: logs $out/master.mcap $out/slave.mcap"
echo "netns-pair: summaries $out/master-summary.json $out/slave-summary.json; stderr $out/master.stderr.txt $out/slave.stderr.txt"
if ((rc_m != 0 || rc_s != 0)); then
    for role in master slave; do
        echo "--- $role stderr (last lines) ---" >&2
        tail -n 3 "$out/$role.stderr.txt" >&2 || true
    done
    exit 1
fi
