#!/usr/bin/env bash
# Chaos test (not a CI test): run deploy/launch.sh CONFIG for MINUTES, kill -9 one random role
# process (router, learner, an actor, the eval actor, the extractor) every SECONDS, then report what
# survived: kills by role, restarts, frames trained, evaluations written, whether the histories
# stayed monotonic. The report goes to stdout and to <run dir>/chaos-report.md.
#
#   deploy/chaos.sh CONFIG [--minutes M] [--every S] [launch.sh options...]
#
# Environment: ORLA as for launch.sh.
set -euo pipefail

usage() { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-2}"; }
[[ $# -ge 1 ]] || usage
[[ "$1" == "-h" || "$1" == "--help" ]] && usage 0
config=$1; shift
minutes=30; every=60; extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --minutes) minutes=$2; shift 2 ;;
    --every) every=$2; shift 2 ;;
    *) extra+=("$1"); shift ;;
  esac
done
[[ "$minutes" =~ ^[0-9]+$ && "$every" =~ ^[1-9][0-9]*$ ]] || { echo "chaos.sh: --minutes and --every take whole numbers" >&2; exit 2; }

here=$(cd "$(dirname "$0")/.." && pwd)
stamp=$(date +%Y%m%d-%H%M%S)-$$
run_id=chaos-$stamp
run_dir=runs/chaos-$stamp
port=7447
while (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; do port=$((port + 1)); done
mkdir -p runs
"$here/deploy/launch.sh" "$config" --run-dir "$run_dir" --run-id "$run_id" --port "$port" "${extra[@]}" 2>"$run_dir.launch.err" &
launch=$!
trap 'kill -TERM $launch 2>/dev/null; wait $launch 2>/dev/null; exit 130' INT TERM

# The role processes of this run (orla binaries, not their bash supervisors): "pid role".
roles() {
  pgrep -a -f -- "$run_id|router --listen tcp/127.0.0.1:$port" | while read -r pid exe sub rest; do
    # The binary itself (whatever its name), not a bash supervisor or pgrep's own shell.
    [[ "$sub" =~ ^(router|learner|actor|extractor)$ && "$(basename "$exe")" != bash ]] || continue
    [[ "$sub" == router || "$rest" == *"$run_id"* ]] || continue
    case "$sub" in
      actor) [[ "$rest" == *--eval* ]] && echo "$pid eval" || echo "$pid actor" ;;
      *) echo "$pid $sub" ;;
    esac
  done
}

declare -A kills=()
t0=$SECONDS
sleep 10 & wait $! || true
while kill -0 "$launch" 2>/dev/null && (( SECONDS - t0 < minutes * 60 )); do
  mapfile -t up < <(roles)
  if [[ ${#up[@]} -gt 0 ]]; then
    victim=${up[RANDOM % ${#up[@]}]}
    pid=${victim%% *}; role=${victim#* }
    if kill -KILL "$pid" 2>/dev/null; then
      kills[$role]=$(( ${kills[$role]:-0} + 1 ))
      echo "chaos.sh: $(( SECONDS - t0 )) s: kill -9 $role (pid $pid)" >&2
    fi
  fi
  sleep "$every" & wait $! || true
done
finished=yes
if kill -0 "$launch" 2>/dev/null; then
  finished="no (stopped after $minutes min)"
  kill -TERM "$launch" 2>/dev/null || true
fi
status=0; wait "$launch" || status=$?

metrics="$run_dir/metrics.jsonl"
last() { tail -n 1 "$metrics" 2>/dev/null | grep -o "\"$1\":[0-9]*" | head -n1 | cut -d: -f2; }
monotonic() { grep -o '"frames":[0-9]*' "$1" 2>/dev/null | cut -d: -f2 | awk 'NR > 1 && $1 < prev { bad = 1 } { prev = $1 } END { print bad ? "no" : "yes" }'; }
lines() { cat "$1" 2>/dev/null | wc -l; }
total=0; for r in "${!kills[@]}"; do total=$((total + kills[$r])); done
{
  echo "# Chaos run $run_id"
  echo
  echo "- config: \`$config\`, $minutes min, a kill -9 every $every s; launch.sh exit status $status; finished: $finished"
  echo "- kills: $total ($(for r in "${!kills[@]}"; do printf '%s %s, ' "$r" "${kills[$r]}"; done | sed 's/, $//'))"
  echo "- restarts by launch.sh: $(grep -c 'restart' "$run_dir/logs/launch.log" 2>/dev/null || echo 0)"
  echo "- frames trained: $(last frames), updates: $(last updates), weights version: $(last 'weights/version')"
  echo "- evaluations written: $(lines "$run_dir/eval.jsonl")"
  echo "- lines set aside on resume: metrics $(lines "$run_dir/metrics.discarded.jsonl"), eval $(lines "$run_dir/eval.discarded.jsonl")"
  echo "- frames monotonic: metrics $(monotonic "$metrics"), eval $(monotonic "$run_dir/eval.jsonl")"
} | tee "$run_dir/chaos-report.md"
