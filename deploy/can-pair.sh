#!/usr/bin/env bash
# A full teleoperation run over CAN without hardware, on this host: two simulated drives
# (python -m sim.can_motor) on udp_multicast, `teleop slave` and `teleop master` driving them over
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
for role in slave master; do
  timeout -s KILL "$BOUND" "$PY" -m sim.can_motor --config "deploy/$role-can-sim.toml" \
      --protocol "$PROTO" --trace "$OUT/$role-drive.mcap" --duration-s "$BOUND" \
      > "$OUT/$role-drive.txt" 2>&1 &
  pids+=($!)
done
for _ in $(seq 100); do grep -q ready "$OUT/slave-drive.txt" "$OUT/master-drive.txt" 2>/dev/null \
  && [ "$(grep -l ready "$OUT"/*-drive.txt | wc -l)" = 2 ] && break; sleep 0.1; done
for role in slave master; do
  timeout -s KILL "$BOUND" "$TELEOP" "$role" --config "deploy/$role-can-sim.toml" \
      --set actuator.kind="\"$PROTO\"" --set runtime.duration_s="$DUR" \
      --log "$OUT/$role.mcap" --summary "$OUT/$role-summary.json" &
  pids+=($!)
done
rc=0
wait "${pids[2]}" || rc=$?
wait "${pids[3]}" || rc=$?
echo "can-pair: logs in $OUT (sides exit $rc)"
exit "$rc"
