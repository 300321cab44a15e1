#!/usr/bin/env bash
# Start one orla run as separate processes on this machine: a Zenoh router (unless --connect names
# one), the learner, N actors per training instance, the eval actor and (method `orla`) the
# extractor service. One log per process goes to <run dir>/logs/; Ctrl-C (or SIGTERM) stops them.
#
#   deploy/launch.sh CONFIG [--actors-per-instance N] [--connect ENDPOINT] [--port P]
#                           [--run-dir DIR] [--run-id ID] [--set KEY=VALUE]...
#   deploy/launch.sh --resume RUN_DIR [the same options but --run-dir]
#
# Environment: ORLA (the binary; default target/release/orla if built, else `orla` on PATH).
# See deploy/README.md for actors on other machines.
set -euo pipefail

usage() { sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }
[[ $# -ge 1 ]] || usage
[[ "$1" == "-h" || "$1" == "--help" ]] && usage 0
resume=""
if [[ "$1" == "--resume" ]]; then
  [[ $# -ge 2 ]] || usage
  resume=$2; shift 2
  config="$resume/config.toml"
else
  config=$1; shift
fi
[[ -f "$config" ]] || { echo "launch.sh: config $config: no such file" >&2; exit 2; }

per=""; connect=""; port=7447; run_dir=""; run_id=""; sets=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --actors-per-instance) per=$2; shift 2 ;;
    --connect) connect=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --run-dir) run_dir=$2; shift 2 ;;
    --run-id) run_id=$2; shift 2 ;;
    --set) sets+=(--set "$2"); shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "launch.sh: unknown argument $1" >&2; usage ;;
  esac
done
[[ -z "$per" || "$per" =~ ^[1-9][0-9]*$ ]] || { echo "launch.sh: --actors-per-instance $per: expected a positive integer" >&2; exit 2; }

here=$(cd "$(dirname "$0")/.." && pwd)
orla=${ORLA:-}
if [[ -z "$orla" ]]; then
  if [[ -x "$here/target/release/orla" ]]; then orla="$here/target/release/orla"; else orla=orla; fi
fi
command -v "$orla" >/dev/null || { echo "launch.sh: no orla binary ($orla); build with cargo build --release or set ORLA" >&2; exit 2; }

stamp=$(date +%Y%m%d-%H%M%S)
name=$(sed -n 's/^name *= *"\(.*\)"/\1/p' "$config" | head -n1)
name=${name:-run}
run_id=${run_id:-$name-$stamp}
if [[ -n "$resume" ]]; then
  run_dir=$resume
else
  run_dir=${run_dir:-runs/$name-$stamp}
  [[ -e "$run_dir/config.toml" ]] && { echo "launch.sh: $run_dir already holds a run (use --resume $run_dir)" >&2; exit 2; }
fi
mkdir -p "$run_dir/logs"
logs="$run_dir/logs"
endpoint=${connect:-tcp/127.0.0.1:$port}
common=(--run-id "$run_id" --connect "$endpoint" "${sets[@]}")
[[ -n "$per" ]] && common+=(--set "distributed.actors_per_instance=$per")
per=${per:-1}

pids=()
stop() {
  trap - INT TERM
  echo "launch.sh: stopping ${#pids[@]} processes" >&2
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  # Bounded: anything still up after 30 s is killed.
  for _ in $(seq 300); do
    alive=0; for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    [[ $alive -eq 0 ]] && break; sleep 0.1
  done
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null || true; done
}
trap 'stop; exit 130' INT TERM

if [[ -z "$connect" ]]; then
  "$orla" router --listen "$endpoint" >>"$logs/router.log" 2>&1 & pids+=($!)
fi
if [[ -n "$resume" ]]; then
  "$orla" learner --resume "$run_dir" "${common[@]}" >>"$logs/learner.log" 2>&1 & learner=$!
else
  "$orla" learner --run-dir "$run_dir" --config "$config" "${common[@]}" >"$logs/learner.log" 2>&1 & learner=$!
fi
pids+=($learner)
common=(--config "$config" "${common[@]}")
mapfile -t instances < <("$orla" actor --list-instances "${common[@]}")
for line in "${instances[@]}"; do
  i=${line%% *}
  for ((j = 0; j < per; j++)); do
    id=$((i * per + j))
    "$orla" actor --instance "$i" --id "$id" "${common[@]}" >>"$logs/actor-$id.log" 2>&1 & pids+=($!)
  done
done
"$orla" actor --eval --id 0 "${common[@]}" >>"$logs/eval.log" 2>&1 & pids+=($!)
# Method `orla`: the actors read the extractor service (for other methods it exits at once).
"$orla" extractor serve "${common[@]}" >>"$logs/extractor.log" 2>&1 & pids+=($!)
echo "launch.sh: run $run_id in $run_dir: router $endpoint, ${#instances[@]} instances x $per actors, logs in $logs" >&2

status=0
wait "$learner" || status=$?
stop
[[ $status -eq 0 ]] && tail -n 8 "$logs/learner.log"
exit $status
