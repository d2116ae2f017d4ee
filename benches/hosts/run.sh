#!/usr/bin/env bash
# One swarm on one host (iceoryx2) beside the same swarm split over two network namespaces
# (Zenoh, mutual TLS over QUIC, over a veth pair): the world and agents 0..N/2-1 in one,
# agents N/2..N-1 in the
# other, started by scripts/agents.sh. Needs root (ip netns). Addresses 198.18.77.0/24 exist
# only inside the two namespaces; everything is removed on exit, also on failure.
#   benches/hosts/run.sh [OUT] [AGENTS] [murmur flags...]
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${1:-runs/hosts}; N=${2:-16}; shift $(( $# >= 2 ? 2 : $# )) || true
FLAGS=("$@")
[ ${#FLAGS[@]} -gt 0 ] || FLAGS=(--policy learned --comm broadcast --mode realtime --seed 1)
MURMUR_ORT_DYLIB=$(scripts/setup_ort.sh); export MURMUR_ORT_DYLIB
cargo build --release --locked --bins >&2
W=mmhw$$ A=mmha$$
cleanup() { ip netns pids $A 2>/dev/null | xargs -r kill -9; ip netns pids $W 2>/dev/null | xargs -r kill -9
            ip netns del $A 2>/dev/null || true; ip netns del $W 2>/dev/null || true; }
trap cleanup EXIT
ip netns add $W; ip netns add $A
ip link add vw$$ type veth peer name va$$
ip link set vw$$ netns $W; ip link set va$$ netns $A
ip -n $W addr add 198.18.77.1/24 dev vw$$; ip -n $A addr add 198.18.77.2/24 dev va$$
for ns in $W $A; do ip -n $ns link set lo up; done
ip -n $W link set vw$$ up; ip -n $A link set va$$ up
mkdir -p "$OUT"
# Mutual TLS over QUIC, as across real hosts (SECURITY.md): certificates for this run.
target/release/murmur certs --out "$OUT/certs" --agents "$N" --world-host 198.18.77.1 >&2
echo "== iceoryx2, one host" >&2
target/release/murmur-world --scenario circle --agents "$N" "${FLAGS[@]}" --out "$OUT/iox" --run-id hx$$ >/dev/null
echo "== zenoh, two namespaces" >&2
HALF=$((N / 2))
ip netns exec $W target/release/murmur-world --scenario circle --agents "$N" "${FLAGS[@]}" \
  --transport zenoh --zenoh-listen quic/198.18.77.1:7447 --zenoh-tls "$OUT/certs" \
  --remote-agents "$HALF-$((N - 1))" \
  --run-id hz$$ --out "$OUT/zenoh" >/dev/null &
WORLD=$!
# The agents get the policy flags the world was given (all but the scenario's and the seed).
AFLAGS=(); skip=0
for f in "${FLAGS[@]}"; do
  if [ $skip = 1 ]; then AFLAGS+=("$f"); skip=0; continue; fi
  case "$f" in --policy|--comm|--mode|--comm-deadline-ms|--model|--sched) AFLAGS+=("$f"); skip=1 ;; esac
done
ip netns exec $A scripts/agents.sh --run-id hz$$ --agents "$N" --ids "$HALF-$((N - 1))" \
  --connect quic/198.18.77.1:7447 --tls "$OUT/certs" -- "${AFLAGS[@]}" &
wait $WORLD
python3 - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
print("| transport | ticks | SR | requests sent / answered / timed out | RTT p50 / p99 / max µs | deadline misses | wall s |")
print("|---|---:|---:|---:|---:|---:|---:|")
for t in ["iox", "zenoh"]:
    s = json.load(open(f"{out}/{t}/summary.json"))
    r, l = s["requests"], s["latency_us"]
    print(f"| {t} | {s['ticks']} | {s['sr']:.2f} | {r['sent']} / {r['answered']} / {r['timed_out']} | "
          f"{l['p50']} / {l['p99']} / {l['max']} | {s['deadline_misses']} | {s['wall_s']:.1f} |")
PY
