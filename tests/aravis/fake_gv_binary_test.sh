#!/usr/bin/env bash
# `micromanip-cli grab` against Debian's own GigE Vision simulator, the arv-fake-gv-camera-0.8
# program of aravis-tools, on 127.0.0.1 with its packet loss on (2 GVSP packets in 1000), inside a
# network namespace of the test's own (so discovery and the fixed UDP port 3956 meet no other
# program). The frames it reports are saved, each with its metadata, and the lost packets are
# counted; then the simulator is stopped and a second grab is a device fault (exit 3), not a hang.
#   fake_gv_binary_test.sh MICROMANIP_CLI ARV_FAKE_GV_CAMERA OUT_DIR
set -euo pipefail
cli=$1
fake=$2
out=$3
if [ -z "${UMANIP_IN_NETNS:-}" ]; then
  if ! unshare -rn true 2>/dev/null; then
    echo "SKIP: no network namespace can be made here (unshare -rn)"
    exit 77
  fi
  UMANIP_IN_NETNS=1 exec unshare -rn "$0" "$@"
fi
ip link set lo up
rm -rf "$out"
mkdir -p "$out"
"$fake" -i 127.0.0.1 -s GRAB0001 -r 2 >"$out/fake.log" 2>&1 &
fake_pid=$!
trap 'kill $fake_pid 2>/dev/null || true' EXIT
sleep 1.5
report=$("$cli" grab --camera 127.0.0.1 --frames 30 --out "$out/frames")
echo "$report"
pngs=$(ls "$out/frames"/frame-*.png | wc -l)
jsons=$(ls "$out/frames"/frame-*.json | wc -l)
[ "$pngs" -eq 30 ] || { echo "FAIL: $pngs frames saved, 30 reported"; exit 1; }
[ "$jsons" -eq 30 ] || { echo "FAIL: $jsons metadata files for 30 frames"; exit 1; }
grep -q '"frames": 30' <<<"$report" || { echo "FAIL: the report does not say 30 frames"; exit 1; }
missing=$(grep -o '"missing_packets": [0-9]*' <<<"$report" | grep -o '[0-9]*$')
[ "${missing:-0}" -gt 0 ] || { echo "FAIL: packet loss on, but no missing packet counted"; exit 1; }
kill $fake_pid
wait $fake_pid 2>/dev/null || true
rc=0
timeout 60 "$cli" grab --camera 127.0.0.1 --frames 5 --out "$out/after-stop" >/dev/null 2>"$out/after-stop.err" || rc=$?
cat "$out/after-stop.err"
[ "$rc" -eq 3 ] || { echo "FAIL: a grab from a stopped simulator ended with $rc, not 3 (device fault)"; exit 1; }
echo "PASS: 30 frames and their metadata saved with $missing packets lost; a stopped camera is exit 3"
