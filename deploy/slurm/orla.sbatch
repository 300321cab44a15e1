#!/usr/bin/env bash
#SBATCH --job-name=orla
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=1
#SBATCH --signal=B:TERM@120
#SBATCH --output=orla-%j.out
# One orla run as a Slurm job. The first node of the allocation (where this script runs) holds a
# Zenoh router, the learner, the eval actor and (method `orla`) the extractor service; every other
# node runs its own router, connected to the first, and a share of the actors (N per training
# instance, spread round-robin); with one node the actors run beside the learner. Every role runs
# under the supervisor of deploy/launch.sh (restarted when it dies) and logs to
# <run dir>/logs/. The secure profile is on: TLS over TCP (QUIC with --link quic), mutual
# certificates, passwords and the routers' access control, with keys made in <run dir>/keys (one
# identity per actor: an actor may put experience only under its own id) unless --keys names one.
#
#   sbatch [--nodes=N] [--time=T] deploy/slurm/orla.sbatch CONFIG [--actors-per-instance N]
#          [--run-dir DIR] [--run-id ID] [--set KEY=VALUE]... [--keys DIR | --insecure] [--port P]
#          [--link tls|quic]
#   sbatch deploy/slurm/orla.sbatch --resume RUN_DIR [the same options but --run-dir]
#
# Submit from the repository root (or set ORLA_HOME to it); the run directory must be on a file
# system every node sees. ORLA is the binary (default $ORLA_HOME/target/release/orla, else `orla`
# on PATH). `scancel` (or the time limit, by --signal=B:TERM@120) stops the run cleanly: the
# learner writes a checkpoint first, and `--resume RUN_DIR` continues it in a new job. Exit
# status: the learner's (0 once it has trained its frames and run its final evaluation).
set -euo pipefail

launcher=orla.sbatch
usage() { sed -n '7,25p' "${ORLA_HOME:-${SLURM_SUBMIT_DIR:-.}}/deploy/slurm/orla.sbatch" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }
home=${ORLA_HOME:-${SLURM_SUBMIT_DIR:-$(pwd)}}
[[ -f "$home/deploy/supervise.sh" ]] || {
  echo "$launcher: $home is not an orla checkout (no deploy/supervise.sh): submit from the repository root or set ORLA_HOME" >&2
  exit 2
}
[[ -n "${SLURM_JOB_ID:-}" ]] || { echo "$launcher: not inside a Slurm job: submit it with sbatch" >&2; exit 2; }
[[ $# -ge 1 ]] || usage
resume=""
if [[ "$1" == "--resume" ]]; then
  [[ $# -ge 2 ]] || usage
  resume=$2; shift 2
  config="$resume/config.toml"
else
  config=$1; shift
fi
[[ -f "$config" ]] || { echo "$launcher: config $config: no such file" >&2; exit 2; }

per=1; run_dir=""; run_id=""; sets=(); keys=""; insecure=0; port=""; link=tls; link_given=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --actors-per-instance) per=$2; shift 2 ;;
    --run-dir) run_dir=$2; shift 2 ;;
    --run-id) run_id=$2; shift 2 ;;
    --set) sets+=(--set "$2"); shift 2 ;;
    --keys) keys=$2; shift 2 ;;
    --insecure) insecure=1; shift ;;
    --port) port=$2; shift 2 ;;
    --link) link=$2; link_given=1; shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "$launcher: unknown argument $1" >&2; usage ;;
  esac
done
[[ "$per" =~ ^[1-9][0-9]*$ ]] || { echo "$launcher: --actors-per-instance $per: expected a positive integer" >&2; exit 2; }
[[ -z "$port" || "$port" =~ ^[1-9][0-9]*$ ]] || { echo "$launcher: --port $port: expected a port number" >&2; exit 2; }
[[ "$link" == tls || "$link" == quic ]] || { echo "$launcher: --link $link: expected tls or quic" >&2; exit 2; }
[[ -n "$link_given" && $insecure -eq 1 ]] && { echo "$launcher: --link picks the secure profile's link: it does nothing with --insecure" >&2; exit 2; }
[[ -n "$keys" && $insecure -eq 1 ]] && { echo "$launcher: --keys and --insecure exclude each other" >&2; exit 2; }

orla=${ORLA:-}
if [[ -z "$orla" ]]; then
  if [[ -x "$home/target/release/orla" ]]; then orla="$home/target/release/orla"; else orla=orla; fi
fi
command -v "$orla" >/dev/null || { echo "$launcher: no orla binary ($orla); build with cargo build --release or set ORLA" >&2; exit 2; }

mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
head=${nodes[0]}
name=$(sed -n 's/^name *= *"\(.*\)"/\1/p' "$config" | head -n1)
name=${name:-run}
run_id=${run_id:-$name-slurm$SLURM_JOB_ID}
if [[ -n "$resume" ]]; then
  run_dir=$resume
else
  run_dir=${run_dir:-runs/$name-slurm$SLURM_JOB_ID}
  [[ -e "$run_dir/config.toml" ]] && { echo "$launcher: $run_dir already holds a run (use --resume $run_dir)" >&2; exit 2; }
fi
mkdir -p "$run_dir/logs"
run_dir=$(cd "$run_dir" && pwd)
logs="$run_dir/logs"
# shellcheck source=deploy/supervise.sh
source "$home/deploy/supervise.sh"

# A port nothing on this node listens on yet, from 7447 up.
if [[ -z "$port" ]]; then
  port=7447
  while port_taken "$port"; do port=$((port + 1)); done
fi
mapfile -t instances < <("$orla" actor --list-instances --config "$config" "${sets[@]}")
[[ ${#instances[@]} -gt 0 ]] || { echo "$launcher: $config lists no training instances" >&2; exit 2; }
actors=$(( ${#instances[@]} * per ))
if [[ $insecure -eq 1 ]]; then
  scheme=tcp; security=()
else
  if [[ -z "$keys" ]]; then
    keys="$run_dir/keys"
    if [[ ! -f "$keys/ca.pem" ]]; then
      hosts=(); for n in "${nodes[@]}"; do hosts+=(--router-host "$n"); done
      "$orla" keys init "$keys" "${hosts[@]}" --actors "$actors" >/dev/null
    fi
  fi
  [[ -f "$keys/ca.pem" ]] || { echo "$launcher: --keys $keys: no keys there (make them with: orla keys init $keys --router-host NODE...)" >&2; exit 2; }
  scheme=$link; security=(--secure "$keys")
fi
local_endpoint=$scheme/localhost:$port
# A role left without any router for 90 s exits (the learner after a checkpoint) for its
# supervisor to restart: Zenoh never retries a link closed while it was being opened.
common=(--run-id "$run_id" --connect "$local_endpoint" "${security[@]}" "${sets[@]}" --exit-alone-after 90
  --set "distributed.actors_per_instance=$per")

learner_cmd() {
  if [[ -f "$run_dir/checkpoints/latest" ]]; then
    exec "$orla" learner --resume "$run_dir" "${common[@]}"
  else
    exec "$orla" learner --run-dir "$run_dir" --config "$config" "${common[@]}"
  fi
}

t0=$SECONDS
supervise router "$logs/router-$head.log" -1 "$orla" router --listen "$scheme/0.0.0.0:$port" --run-id "$run_id" \
  "${security[@]}"
supervise learner "$logs/learner.log" -1 learner_cmd
learner=${pids[-1]}
common=(--config "$config" "${common[@]}")
supervise "eval actor" "$logs/eval.log" -1 "$orla" actor --eval --id 0 "${common[@]}"
supervise extractor "$logs/extractor.log" -1 "$orla" extractor serve "${common[@]}"

# The actors: ids instance * N + j, actor k on worker node k mod (nodes - 1), or here alone.
workers=$(( ${#nodes[@]} - 1 ))
if [[ $workers -eq 0 ]]; then
  for line in "${instances[@]}"; do
    i=${line%% *}
    for ((j = 0; j < per; j++)); do
      id=$((i * per + j))
      supervise "actor $id" "$logs/actor-$id.log" -1 "$orla" actor --instance "$i" --id "$id" "${common[@]}"
    done
  done
else
  ids=()
  for line in "${instances[@]}"; do ids+=("${line%% *}"); done
  srun --nodes="$workers" --ntasks="$workers" --ntasks-per-node=1 --relative=1 --kill-on-bad-exit=0 \
    bash "$home/deploy/slurm/node.sh" --orla "$orla" --head "$head" --port "$port" --scheme "$scheme" \
    --workers "$workers" --per "$per" --instances "${ids[*]}" --logs "$logs" -- "${common[@]}" \
    >>"$logs/srun.log" 2>&1 &
  pids+=($!)
fi
say "job $SLURM_JOB_ID, run $run_id in $run_dir: router $scheme/$head:$port, ${#instances[@]} instances x $per actors on ${#nodes[@]} node(s), logs in $logs"

trap 'say "stop requested: the learner checkpoints first"; stop; exit 143' INT TERM
status=0
wait "$learner" || status=$?
trap - INT TERM
stop
say "the learner exited with status $status after $((SECONDS - t0)) s"
[[ $status -eq 0 ]] && tail -n 8 "$logs/learner.log"
exit $status
