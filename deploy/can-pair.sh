#!/usr/bin/env bash
# A full teleoperation run over CAN without hardware, on this host: two simulated drives
# (python -m sim.drives.pair: one process, one thread serving both buses) on udp_multicast, `teleop slave` and `teleop master` driving them over
# Zenoh on loopback (deploy/{master,slave}-can-sim.toml). Every process is bounded by `timeout`
# and all are ended on exit. Logs go to OUT (default out/can-pair).
#   deploy/can-pair.sh [odrive|mit] [DURATION_S] [OUT]
# For the comparison with the in-process simulator use: teleop demo --can odrive --duration 9
set -euo pipefail
cd "$(dirname "$0")/.."
PROTO=${1:-odrive}; DUR=${2:-20}; OUT=${3:-out/can-pair}
PY=${PYTHON:-.venv/bin/python}; TELEOP=${TELEOP:-.venv/bin/teleop}
BOUND=$(( ${DUR%.*} + 60 ))
mkdir -p "$OUT"
pids=()
cleanup() { for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT INT TERM
timeout -s KILL "$BOUND" "$PY" -m sim.drives.pair --protocol "$PROTO" --group 239.74.163.2 \
    --port 43113 --trace "master=$OUT/master-drive.mcap" --trace "slave=$OUT/slave-drive.mcap" \
    --duration-s "$BOUND" > "$OUT/drives.txt" 2>&1 &
pids+=($!)
for _ in $(seq 100); do grep -q ready "$OUT/drives.txt" 2>/dev/null && break; sleep 0.1; done
for role in slave master; do
  timeout -s KILL "$BOUND" "$TELEOP" "$role" --config "deploy/$role-can-sim.toml" \
      --set actuator.kind="\"$PROTO\"" --set runtime.duration_s="$DUR" \
      --log "$OUT/$role.mcap" --summary "$OUT/$role-summary.json" &
  pids+=($!)
done
rc=0
wait "${pids[1]}" || rc=$?
wait "${pids[2]}" || rc=$?
echo "can-pair: logs in $OUT (sides exit $rc)"
exit "$rc"
