#!/usr/bin/env bash
# Scaling of `orla train` (one process: an embedded router, the learner, N actors per training
# instance, the eval actor) against actors per instance, at two replay ratios: frames/s and
# updates/s over the run, weights versions published a second, the process's peak RSS. One line of
# a Markdown table per run, on stdout. Quiet the machine first: every figure is CPU-bound.
#
#   bench/scaling.sh [FRAMES] [CONFIG]      (ORLA: the binary, default target/release/orla)
set -euo pipefail
frames=${1:-40000}
config=${2:-configs/column-balls/ggat-dqn.toml}
here=$(cd "$(dirname "$0")/.." && pwd)
orla=${ORLA:-$here/target/release/orla}
work=$(mktemp -d /tmp/orla-scaling-XXXXXX)
trap 'rm -rf "$work"' EXIT
echo "| train_every | actors per instance | actors | frames/s | updates/s | weights versions/s | peak RSS (MiB) |"
echo "|---|---|---|---|---|---|---|"
for every in 4 64; do
  for per in 1 2 4 8 16; do
    name=s$every-$per
    /usr/bin/time -f "%M" -o "$work/$name.rss" "$orla" train --quiet --config "$config" \
      --set run.out_dir="$work" --set run.name="$name" --set train.frames="$frames" \
      --set train.eval_every="$frames" --set train.eval_episodes=1 --set train.baseline_episodes=1 \
      --set train.log_every=$((frames / 10)) --set dqn.train_every="$every" \
      --set distributed.actors_per_instance="$per" >"$work/$name.log" 2>&1 \
      || { echo "run $name failed: $(tail -n 3 "$work/$name.log")" >&2; exit 1; }
    python3 - "$work/$name/metrics.jsonl" "$work/$name.rss" "$every" "$per" <<'PY'
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1])]
first, last = lines[0], lines[-1]
wall = last["wall_s"] - first["wall_s"]
fps = (last["frames"] - first["frames"]) / wall
ups = (last["updates"] - first["updates"]) / wall
wps = (last["weights/version"] - first["weights/version"]) / wall
rss = int(open(sys.argv[2]).read().split()[-1]) / 1024
actors = last["members/actors"]
print(f"| {sys.argv[3]} | {sys.argv[4]} | {actors} | {fps:,.0f} | {ups:,.0f} | {wps:,.1f} | {rss:,.0f} |")
PY
  done
done
