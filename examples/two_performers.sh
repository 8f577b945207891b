#!/usr/bin/env bash
# Two performers into one monitor: two replays of different clips, each its own stream name;
# a listener per performer filters the events by topic prefix.
#
#   examples/two_performers.sh [CLIP_A] [CLIP_B]      (--help for this text)
set -euo pipefail
if [ "${1:-}" = "--help" ] || [ "${1:-}" = "-h" ]; then
    sed -n '2,6p' "$0" | sed 's/^# \{0,1\}//'
    exit 0
fi
here="$(cd "$(dirname "$0")/.." && pwd)"
kfm="${KFM:-$here/.venv/bin/kfm}"
a="${1:-$here/replay/data/cmu_16_15_mb75.bvh}"
b="${2:-$here/../shared/data/bvh/bandai_1_kick_normal_001.bvh}"
[ -n "${2:-}" ] || [ -e "$b" ] || b="$here/tests/data/cmu/16_15.amc"   # a bare clone: the shipped CMU trial
port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
mocap="tcp://127.0.0.1:$(port)"; events="tcp://127.0.0.1:$(port)"
out="$(mktemp -d)"
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$out"' EXIT

"$kfm" monitor --zmq "$mocap" --events "$events" --until-end --stats-every 0 2> "$out/monitor.log" &
monitor=$!
until grep -q "listening on" "$out/monitor.log"; do   # wait for the monitor's own word that it is up
    kill -0 $monitor 2>/dev/null || { cat "$out/monitor.log"; exit 1; }
    sleep 0.1
done
"$kfm" listen "$events" --topic keyframe.alice --count 3 --timeout 60 --no-pose > "$out/alice.jsonl" &
"$kfm" listen "$events" --topic keyframe.bob --count 3 --timeout 60 --no-pose > "$out/bob.jsonl" &
"$kfm" replay "$a" --zmq "$mocap" --stream alice --speed 2 --loop --frames 2000 2> /dev/null &
"$kfm" replay "$b" --zmq "$mocap" --stream bob --speed 2 --loop --frames 500 2> /dev/null &
wait $monitor
echo "alice (first 3 events):"; cat "$out/alice.jsonl"
echo "bob (first 3 events):"; cat "$out/bob.jsonl"
tail -n 1 "$out/monitor.log"
