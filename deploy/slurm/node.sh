#!/usr/bin/env bash
# One worker node of deploy/slurm/orla.sbatch (run there by srun, one task per node): a Zenoh
# router connected to the first node's, and this node's share of the actors (actor k runs on
# worker k mod WORKERS, this worker being SLURM_PROCID), each under the launchers' supervisor and
# logging to LOGS. SIGTERM (scancel, or the job's end) stops them all.
#
#   node.sh --orla BIN --head HOST --port P --scheme tcp|tls|quic --workers W --per N
#           --instances "I0 I1 ..." --logs DIR -- ROLE_ARGS...
set -euo pipefail

node=${SLURMD_NODENAME:-$(hostname -s)}
launcher="node.sh[$node]"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --orla) orla=$2; shift 2 ;;
    --head) head=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --scheme) scheme=$2; shift 2 ;;
    --workers) workers=$2; shift 2 ;;
    --per) per=$2; shift 2 ;;
    --instances) read -r -a instances <<<"$2"; shift 2 ;;
    --logs) logs=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "$launcher: unknown argument $1" >&2; exit 2 ;;
  esac
done
common=("$@")
rank=${SLURM_PROCID:?node.sh runs as a task of srun}
security=(); run_id=()
for ((a = 0; a < ${#common[@]}; a++)); do
  [[ "${common[a]}" == "--secure" ]] && security=(--secure "${common[a + 1]}")
  [[ "${common[a]}" == "--run-id" ]] && run_id=(--run-id "${common[a + 1]}")
done
# shellcheck source=deploy/supervise.sh
source "$(dirname "$0")/../supervise.sh"


supervise "router $node" "$logs/router-$node.log" -1 "$orla" router \
  --listen "$scheme/localhost:$port" --connect "$scheme/$head:$port" "${run_id[@]}" "${security[@]}"
mine=0
for i in "${instances[@]}"; do
  for ((j = 0; j < per; j++)); do
    id=$((i * per + j))
    (( id % workers == rank )) || continue
    supervise "actor $id" "$logs/actor-$id.log" -1 "$orla" actor --instance "$i" --id "$id" "${common[@]}"
    mine=$((mine + 1))
  done
done
say "worker $rank: router $scheme/localhost:$port -> $head:$port, $mine actors"
trap 'stop; exit 0' INT TERM
# Until told to stop: the actors exit on their own when the run ends, the router does not.
while :; do sleep 3600 & wait $! || true; done
