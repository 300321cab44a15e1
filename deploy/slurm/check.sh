#!/usr/bin/env bash
# deploy/slurm/orla.sbatch on a real one-node Slurm cluster on this machine: munged, slurmctld and
# slurmd with a generated slurm.conf, all in a scratch directory, stopped on exit. It submits a
# short secure run with `sbatch --wait` and requires its evaluations; then a longer one, cancelled
# with `scancel` once it trains, which must leave a checkpoint that a job with `--resume`
# continues to the end. It prints each phase's time, the job's start-to-first-update time among
# them.
#
#   [KEEP=1] deploy/slurm/check.sh [FRAMES]      (root, with Debian's slurm-wlm and munge installed;
#                                        ORLA: the binary, default target/release/orla)
#
# Exit status: 0 all held; 1 something did not (the logs are kept and named); 77 not root or no
# Slurm (skipped, with a message).
set -euo pipefail

frames=${1:-3000}
here=$(cd "$(dirname "$0")/../.." && pwd)
orla=${ORLA:-$here/target/release/orla}
for tool in munged mungekey slurmctld slurmd sbatch scancel squeue; do
  if [[ $(id -u) -ne 0 ]] || ! command -v "$tool" >/dev/null; then
    echo "slurm-check: SKIPPED: needs root and Debian's slurm-wlm and munge (no $tool, or not root)" >&2
    exit 77
  fi
done
[[ -x "$orla" ]] || { echo "slurm-check: no orla binary at $orla (cargo build --release, or set ORLA)" >&2; exit 2; }

work=$(mktemp -d /tmp/orla-slurm-XXXXXX)
chmod 755 "$work"
# shellcheck source=deploy/slurm/cluster.sh
source "$here/deploy/slurm/cluster.sh"
cleanup() { stop_cluster; }
trap cleanup EXIT
fail() {
  echo "slurm-check: FAILED: $*; logs in $work" >&2
  for f in "$work"/*.log "$work"/jobs/*.out; do [[ -f "$f" ]] && { echo "--- $f" >&2; tail -n 15 "$f" >&2; }; done
  trap - EXIT; cleanup; exit 1
}

mkdir -p "$work/jobs"
start_munge || fail "munged did not start"
# Ports nothing listens on yet, for slurmctld and slurmd.
port_taken() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
ctl_port=16817; while port_taken "$ctl_port"; do ctl_port=$((ctl_port + 2)); done
host=$(hostname -s)
resources=$(node_resources)
[[ -n "$resources" ]] || fail "slurmd -C printed no node line"
write_slurm_conf orlacheck "$host(127.0.0.1)" "$ctl_port" $((ctl_port + 1)) "NodeName=$host NodeAddr=127.0.0.1 $resources"
slurmctld -D -i -f "$SLURM_CONF" >>"$work/slurmctld.log" 2>&1 &
daemons+=($!)
slurmd -D -f "$SLURM_CONF" -N "$host" >>"$work/slurmd.log" 2>&1 &
daemons+=($!)
t0=$SECONDS
wait_nodes 1 60 || fail "the node did not come up in 60 s ($(sinfo -h -N -o '%T' 2>&1))"
echo "slurm-check: one-node cluster up in $((SECONDS - t0)) s"

config=$here/configs/column-balls/ggat-dqn.toml
short=(--set "train.frames=$frames" --set "train.eval_every=$frames" --set train.eval_episodes=1
  --set train.baseline_episodes=2 --set dqn.learning_starts=200 --set train.log_every=500
  --set train.checkpoint_every=1000 --set distributed.final_eval_timeout_s=120)
submit() { (cd "$here" && ORLA=$orla sbatch --parsable --chdir="$here" "$@"); }
last_eval_frames() { tail -n 1 "$1/eval.jsonl" 2>/dev/null | sed -n 's/^{"frames":\([0-9]*\).*/\1/p'; }

# 1. A whole run, secure, waited for.
t0=$SECONDS
submit --wait --output="$work/jobs/whole.out" deploy/slurm/orla.sbatch "$config" \
  --run-dir "$work/whole" "${short[@]}" >/dev/null || fail "the whole run's job failed"
last=$(last_eval_frames "$work/whole")
(( ${last:-0} >= frames )) || fail "the whole run has no final evaluation (last at ${last:-none} frames)"
grep -q "tls/" "$work/whole/logs/launch.log" || fail "the whole run did not use the secure profile"
[[ -f "$work/whole/keys/actor-2.pem" && ! -e "$work/whole/keys/actor.pem" ]] || fail "the whole run's keys do not give each actor its own identity"
echo "slurm-check: sbatch --wait: a $frames-frame secure run (one identity per actor) trained and evaluated in $((SECONDS - t0)) s"

# 2. A run cancelled once it trains, then resumed in a new job.
long=$((frames * 20))
t0=$SECONDS
job=$(submit --output="$work/jobs/cancelled.out" deploy/slurm/orla.sbatch "$config" \
  --run-dir "$work/cancelled" "${short[@]}" --set "train.frames=$long" --set "train.eval_every=$long")
until [[ -s "$work/cancelled/metrics.jsonl" ]]; do
  (( SECONDS - t0 > 300 )) && fail "job $job logged no update in 300 s"
  squeue -h -j "$job" 2>/dev/null | grep -q . || fail "job $job ended before its first update"
  sleep 0.5
done
echo "slurm-check: job $job: submit to first update $((SECONDS - t0)) s"
scancel "$job"
t1=$SECONDS
while squeue -h -j "$job" 2>/dev/null | grep -q .; do
  (( SECONDS - t1 > 90 )) && fail "job $job still queued 90 s after scancel"
  sleep 0.5
done
[[ -f "$work/cancelled/checkpoints/latest" ]] || fail "the cancelled run left no checkpoint"
grep -q "stop requested" "$work/cancelled/logs/launch.log" || fail "the cancelled job did not stop cleanly"
ckpt=$(sed -n 's/.*"frames": *\([0-9]*\).*/\1/p' "$work/cancelled/checkpoints/$(cat "$work/cancelled/checkpoints/latest")/checkpoint.json" | head -n 1)
logged=$(tail -n 1 "$work/cancelled/metrics.jsonl" | sed -n 's/^{"frames":\([0-9]*\).*/\1/p')
(( ${ckpt:-0} > 0 && ckpt >= ${logged:-0} )) || fail "the cancelled run's last checkpoint (${ckpt:-none} frames) is older than its last metrics line (${logged:-none} frames): no checkpoint at the stop"
echo "slurm-check: scancel: the job stopped in $((SECONDS - t1)) s with a checkpoint at $ckpt frames"

resumed=$((ckpt + frames))
t0=$SECONDS
submit --wait --output="$work/jobs/resumed.out" deploy/slurm/orla.sbatch --resume "$work/cancelled" \
  --set "train.frames=$resumed" --set "train.eval_every=$resumed" >/dev/null || fail "the resumed job failed"
last=$(last_eval_frames "$work/cancelled")
(( ${last:-0} >= resumed )) || fail "the resumed run has no final evaluation at $resumed frames (last at ${last:-none})"
echo "slurm-check: --resume: the run went on from $ckpt to $resumed frames and evaluated, in $((SECONDS - t0)) s"
echo "slurm-check: all held"
if [[ -n "${KEEP:-}" ]]; then echo "slurm-check: kept $work"; else rm -rf "$work"; fi
