#!/usr/bin/env bash
# Starts this host's share of a swarm that spans hosts (--transport zenoh): one murmur-agent
# process per id, connected to the world, logs in runs/<run id>/remote-<id>.log; waits for
# them and fails if any failed. Sets itself up like swarm.sh (release build, ONNX Runtime).
#
#   certificates (once):         target/release/murmur certs --out certs/c16 --agents 16 \
#       --world-host HOST_A      (host B gets ca.pem and agent-8 … agent-15 .pem/.key)
#   host A (world, agents 0-7):  scripts/swarm.sh --scenario circle --agents 16 --seed 1 \
#       --transport zenoh --zenoh-listen quic/0.0.0.0:7447 --zenoh-tls certs/c16 \
#       --remote-agents 8-15 --run-id c16
#   host B (agents 8-15):        scripts/agents.sh --run-id c16 --agents 16 --ids 8-15 \
#       --connect quic/HOST_A:7447 --tls certs/c16
#
# --tls DIR is each agent's --zenoh-tls DIR (it picks its own agent-ID files); without it
# the endpoint is tcp/ and the world must have been started with --zenoh-insecure.
#
# Flags after `--` go to every murmur-agent (they must match the world's: --policy, --comm,
# --mode, --comm-deadline-ms, --model), e.g. `-- --policy learned --mode realtime`.
set -euo pipefail
usage() { echo "usage: scripts/agents.sh --run-id R --agents N --ids A-B[,C...] --connect ENDPOINT [--tls DIR] [-- AGENT FLAGS]" >&2; exit 2; }
RUN="" AGENTS="" IDS="" CONNECT="" TLS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --run-id) RUN=${2:?}; shift 2 ;;
    --agents) AGENTS=${2:?}; shift 2 ;;
    --ids) IDS=${2:?}; shift 2 ;;
    --connect) CONNECT=${2:?}; shift 2 ;;
    --tls) TLS=(--zenoh-tls "$(cd "${2:?}" && pwd)"); shift 2 ;;
    --) shift; break ;;
    *) usage ;;
  esac
done
[ -n "$RUN" ] && [ -n "$AGENTS" ] && [ -n "$IDS" ] && [ -n "$CONNECT" ] || usage
cd "$(dirname "$0")/.."
MURMUR_ORT_DYLIB=$(scripts/setup_ort.sh)
export MURMUR_ORT_DYLIB
cargo build --release --locked --bins >&2
ids=()
for part in ${IDS//,/ }; do
  if [[ $part =~ ^([0-9]+)-([0-9]+)$ ]]; then
    for ((i = BASH_REMATCH[1]; i <= BASH_REMATCH[2]; i++)); do ids+=("$i"); done
  elif [[ $part =~ ^[0-9]+$ ]]; then
    ids+=("$part")
  else
    echo "--ids = $IDS: \`$part\` is not an id or a range A-B" >&2; exit 2
  fi
done
mkdir -p "runs/$RUN"
pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' INT TERM
for i in "${ids[@]}"; do
  target/release/murmur-agent --run-id "$RUN" --id "$i" --agents "$AGENTS" \
    --transport zenoh --zenoh-connect "$CONNECT" ${TLS[@]+"${TLS[@]}"} "$@" >"runs/$RUN/remote-$i.log" 2>&1 &
  pids+=($!)
done
echo "agents.sh: started ${#ids[@]} agents of run $RUN (${ids[*]}), logs in runs/$RUN/" >&2
failed=0
for k in "${!pids[@]}"; do
  wait "${pids[$k]}" || { echo "agent ${ids[$k]} failed: runs/$RUN/remote-${ids[$k]}.log" >&2; failed=1; }
done
exit $failed
