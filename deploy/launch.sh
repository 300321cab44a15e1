#!/usr/bin/env bash
# Start one orla run as separate processes on this machine: a Zenoh router (unless --connect names
# one), the learner, N actors per training instance, the eval actor and (method `orla`) the
# extractor service, each under a supervisor that restarts it when it dies. One log per process
# goes to <run dir>/logs/ (restarts to logs/launch.log); Ctrl-C (or SIGTERM) stops them.
#
#   deploy/launch.sh CONFIG [--actors-per-instance N] [--connect ENDPOINT] [--port P]
#                           [--run-dir DIR] [--run-id ID] [--set KEY=VALUE]... [--no-restart-learner]
#                           [--secure KEYS_DIR [--link tls|quic]]
#   deploy/launch.sh --resume RUN_DIR [the same options but --run-dir]
#
# A role that exits non-zero or is killed is restarted after 1 s, then 2, 4... up to 30 s (back to
# 1 s once it has run for a minute); the learner is restarted with --resume RUN_DIR. With
# --no-restart-learner a dead learner stops the whole run instead (exit status 3). A clean exit is
# final: the learner's ends the run. Environment: ORLA (the binary; default target/release/orla if
# built, else `orla` on PATH). --secure KEYS_DIR (from `orla keys init`) runs every role with the
# secure profile: TLS with its role's certificate (over TCP, or QUIC with --link quic), its
# password, access control on the router. See deploy/README.md for actors on other machines.
set -euo pipefail

usage() { sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }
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

per=""; connect=""; port=""; run_dir=""; run_id=""; sets=(); restart_learner=1; secure=""; link=tls; link_given=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --actors-per-instance) per=$2; shift 2 ;;
    --connect) connect=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --run-dir) run_dir=$2; shift 2 ;;
    --run-id) run_id=$2; shift 2 ;;
    --set) sets+=(--set "$2"); shift 2 ;;
    --no-restart-learner) restart_learner=0; shift ;;
    --secure) secure=$2; shift 2 ;;
    --link) link=$2; link_given=1; shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "launch.sh: unknown argument $1" >&2; usage ;;
  esac
done
[[ -z "$per" || "$per" =~ ^[1-9][0-9]*$ ]] || { echo "launch.sh: --actors-per-instance $per: expected a positive integer" >&2; exit 2; }
[[ -z "$port" || "$port" =~ ^[1-9][0-9]*$ ]] || { echo "launch.sh: --port $port: expected a port number" >&2; exit 2; }
[[ "$link" == tls || "$link" == quic ]] || { echo "launch.sh: --link $link: expected tls or quic" >&2; exit 2; }
[[ -n "$link_given" && -z "$secure" ]] && { echo "launch.sh: --link picks the secure profile's link: it does nothing without --secure" >&2; exit 2; }

here=$(cd "$(dirname "$0")/.." && pwd)
orla=${ORLA:-}
if [[ -z "$orla" ]]; then
  if [[ -x "$here/target/release/orla" ]]; then orla="$here/target/release/orla"; else orla=orla; fi
fi
command -v "$orla" >/dev/null || { echo "launch.sh: no orla binary ($orla); build with cargo build --release or set ORLA" >&2; exit 2; }

launcher=launch.sh
# shellcheck source=deploy/supervise.sh
source "$here/deploy/supervise.sh"
# A port nothing listens on yet, from 7447 up (two launches on one machine get two routers).
if [[ -z "$connect" && -z "$port" ]]; then
  port=7447
  while port_taken "$port"; do port=$((port + 1)); done
fi
# Unique to the millisecond and the process, so two launches never share a run id or directory.
stamp=$(date +%Y%m%d-%H%M%S-%3N)-$$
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
if [[ -n "$secure" ]]; then
  [[ -f "$secure/ca.pem" ]] || { echo "launch.sh: --secure $secure: no keys there (make them with: orla keys init $secure)" >&2; exit 2; }
  endpoint=${connect:-$link/localhost:$port}
  security=(--secure "$secure")
else
  endpoint=${connect:-tcp/127.0.0.1:$port}
  security=()
fi
# A role left without any router for 90 s exits (the learner after a checkpoint) for its
# supervisor to restart: Zenoh never retries a link closed while it was being opened.
common=(--run-id "$run_id" --connect "$endpoint" "${security[@]}" "${sets[@]}" --exit-alone-after 90)
[[ -n "$per" ]] && common+=(--set "distributed.actors_per_instance=$per")
per=${per:-1}

trap 'stop; exit 130' INT TERM

# The learner: from the run's checkpoint when it has one (--resume, or a restart after a crash:
# a fresh learner checkpoints as it starts), else fresh.
learner_cmd() {
  if [[ -f "$run_dir/checkpoints/latest" ]]; then
    exec "$orla" learner --resume "$run_dir" "${common[@]}"
  else
    exec "$orla" learner --run-dir "$run_dir" --config "$config" "${common[@]}"
  fi
}

if [[ -z "$connect" ]]; then
  supervise router "$logs/router.log" -1 "$orla" router --listen "$endpoint" --run-id "$run_id" "${security[@]}"
fi
learner_restarts=-1
[[ $restart_learner -eq 0 ]] && learner_restarts=0
supervise learner "$logs/learner.log" "$learner_restarts" learner_cmd
learner=${pids[-1]}
common=(--config "$config" "${common[@]}")
mapfile -t instances < <("$orla" actor --list-instances "${common[@]}")
for line in "${instances[@]}"; do
  i=${line%% *}
  for ((j = 0; j < per; j++)); do
    id=$((i * per + j))
    supervise "actor $id" "$logs/actor-$id.log" -1 "$orla" actor --instance "$i" --id "$id" "${common[@]}"
  done
done
supervise "eval actor" "$logs/eval.log" -1 "$orla" actor --eval --id 0 "${common[@]}"
# Method `orla`: the actors read the extractor service (for other methods it exits at once).
supervise extractor "$logs/extractor.log" -1 "$orla" extractor serve "${common[@]}"
say "run $run_id in $run_dir: router $endpoint, ${#instances[@]} instances x $per actors, logs in $logs"

status=0
wait "$learner" || status=$?
if [[ $status -ne 0 && $restart_learner -eq 0 ]]; then
  say "the learner died (status $status) and --no-restart-learner is set: stopping the run"
  status=3
fi
stop
[[ $status -eq 0 ]] && tail -n 8 "$logs/learner.log"
exit $status
