#!/usr/bin/env bash
# Memory check (not a CI test): run deploy/launch.sh CONFIG with N actors per training instance for
# MINUTES and sample the learner's resident set size every 10 s, with the frames and the replay
# buffers' fill from its latest metrics line. Prints (and writes to <run dir>/rss.csv)
# `seconds,rss_mib,frames,buffer_fill` lines, then the RSS at the moment the buffers were full
# and at the end.
#
#   deploy/rss.sh CONFIG [--minutes M] [--actors-per-instance N] [launch.sh options...]
set -euo pipefail

[[ $# -ge 1 && "$1" != -h && "$1" != --help ]] || { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
config=$1; shift
minutes=10; extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --minutes) minutes=$2; shift 2 ;;
    *) extra+=("$1"); shift ;;
  esac
done
here=$(cd "$(dirname "$0")/.." && pwd)
stamp=$(date +%Y%m%d-%H%M%S)-$$
run_id=rss-$stamp
run_dir=runs/rss-$stamp
mkdir -p runs
"$here/deploy/launch.sh" "$config" --run-dir "$run_dir" --run-id "$run_id" "${extra[@]}" 2>"$run_dir.launch.err" &
launch=$!
trap 'kill -TERM $launch 2>/dev/null; wait $launch 2>/dev/null; exit 130' INT TERM

learner_pid() { pgrep -f -- "learner .*--run-id $run_id" | while read -r p; do
  [[ "$(basename "$(readlink "/proc/$p/exe")")" != bash ]] && echo "$p"; done | head -n1; }
t0=$SECONDS
full_rss=""
echo "seconds,rss_mib,frames,buffer_fill" | tee "$run_dir.csv"
while kill -0 "$launch" 2>/dev/null && (( SECONDS - t0 < minutes * 60 )); do
  sleep 10 & wait $! || true
  pid=$(learner_pid || true)
  [[ -n "$pid" ]] || continue
  rss=$(awk '/VmRSS/ { printf "%.1f", $2 / 1024 }' "/proc/$pid/status" 2>/dev/null || true)
  line=$(tail -n 1 "$run_dir/metrics.jsonl" 2>/dev/null || true)
  frames=$(grep -o '"frames":[0-9]*' <<<"$line" | head -n1 | cut -d: -f2 || true)
  # The least filled buffer (fills are fractions of each instance's capacity). Before the first
  # metrics line these greps match nothing: `|| true` keeps `set -e` from ending the script.
  fill=$(grep -o '"buffer/fill/[^"]*":[0-9.e-]*' <<<"$line" | cut -d: -f3 | sort -g | head -n1 || true)
  echo "$(( SECONDS - t0 )),$rss,${frames:-0},${fill:-0}" | tee -a "$run_dir.csv"
  if [[ -z "$full_rss" && -n "$fill" ]] && awk "BEGIN { exit !($fill >= 0.999) }"; then full_rss=$rss; fi
done
kill -TERM "$launch" 2>/dev/null || true
wait "$launch" 2>/dev/null || true
mv "$run_dir.csv" "$run_dir/rss.csv" 2>/dev/null || true
echo "learner RSS when the buffers were full: ${full_rss:-never full} MiB; at the end: ${rss:-?} MiB"
