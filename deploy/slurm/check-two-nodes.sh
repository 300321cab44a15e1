#!/usr/bin/env bash
# deploy/slurm/orla.sbatch across two Slurm nodes on this machine: two network namespaces (n1,
# n2) on a bridge, one slurmd in each, slurmctld and munged in the root namespace, a generated
# slurm.conf in a scratch directory. It submits a secure two-node run with `sbatch --wait
# --nodes=2` (router, learner and eval actor on n1; a router and every actor on n2) and requires
# the final evaluation, both routers' logs and every actor's work. Not a CI test: it adds the two
# node names to /etc/hosts for its duration (slurmd needs the host's /sys/fs/cgroup, so it runs
# under nsenter, which does not bind a namespace's own hosts file).
#
#   deploy/slurm/check-two-nodes.sh [FRAMES]    (root; ORLA: the binary, default target/release/orla)
#
# Exit status: 0 the run held; 1 it did not (the logs are kept and named); 77 not root or no Slurm.
set -euo pipefail

frames=${1:-6000}
here=$(cd "$(dirname "$0")/../.." && pwd)
orla=${ORLA:-$here/target/release/orla}
for tool in munged mungekey slurmctld slurmd sbatch nsenter ip; do
  if [[ $(id -u) -ne 0 ]] || ! command -v "$tool" >/dev/null; then
    echo "slurm-two-nodes: SKIPPED: needs root, iproute2, nsenter and Debian's slurm-wlm and munge (no $tool, or not root)" >&2
    exit 77
  fi
done
[[ -x "$orla" ]] || { echo "slurm-two-nodes: no orla binary at $orla (cargo build --release, or set ORLA)" >&2; exit 2; }

tag=$$
net=10.89.$(( tag % 250 ))
bridge=ob$tag
work=$(mktemp -d /tmp/orla-slurm2-XXXXXX)
chmod 755 "$work"
# shellcheck source=deploy/slurm/cluster.sh
source "$here/deploy/slurm/cluster.sh"
hosts_line="# orla slurm two-node check $tag"
cleanup() {
  stop_cluster
  sed -i "/$hosts_line/d" /etc/hosts
  for n in 1 2; do ip netns del "o$tag-n$n" 2>/dev/null || true; done
  ip link del "$bridge" 2>/dev/null || true
}
trap cleanup EXIT
fail() {
  echo "slurm-two-nodes: FAILED: $*; logs in $work" >&2
  for f in "$work"/*.log "$work"/run/logs/*.log; do [[ -f "$f" ]] && { echo "--- $f" >&2; tail -n 8 "$f" >&2; }; done
  trap - EXIT; cleanup; exit 1
}

# The network: a bridge in the root namespace (the controller's side) and one namespace a node.
ip link add "$bridge" type bridge
ip addr add "$net.1/24" dev "$bridge"
ip link set "$bridge" up
for n in 1 2; do
  ns=o$tag-n$n
  ip netns add "$ns"
  ip link add "h$tag$n" type veth peer name "n$tag$n"
  ip link set "h$tag$n" master "$bridge"; ip link set "h$tag$n" up
  ip link set "n$tag$n" netns "$ns"
  ip -n "$ns" addr add "$net.1$n/24" dev "n$tag$n"
  ip -n "$ns" link set "n$tag$n" up; ip -n "$ns" link set lo up
  echo "$net.1$n n$tag-$n $hosts_line" >>/etc/hosts
done

start_munge || fail "munged did not start"
resources=$(node_resources)
write_slurm_conf orlatwo "$(hostname -s)($net.1)" 16917 16918 \
  "NodeName=n$tag-1 NodeAddr=$net.11 $resources" "NodeName=n$tag-2 NodeAddr=$net.12 $resources"
slurmctld -D -i -f "$SLURM_CONF" >>"$work/slurmctld.log" 2>&1 &
daemons+=($!)
for n in 1 2; do
  nsenter --net="/var/run/netns/o$tag-n$n" slurmd -D -f "$SLURM_CONF" -N "n$tag-$n" >>"$work/slurmd-n$n.out" 2>&1 &
  daemons+=($!)
done
t0=$SECONDS
wait_nodes 2 60 || fail "the two nodes did not come up in 60 s ($(sinfo -h -N -o '%N %T' 2>&1 | paste -sd ' '))"
echo "slurm-two-nodes: two-node cluster up in $((SECONDS - t0)) s"

t0=$SECONDS
(cd "$here" && ORLA=$orla sbatch --wait --nodes=2 --chdir="$here" --output="$work/job.out" \
  deploy/slurm/orla.sbatch configs/column-balls/ggat-dqn.toml --actors-per-instance 2 --run-dir "$work/run" \
  --set "train.frames=$frames" --set "train.eval_every=$frames" --set train.eval_episodes=1 \
  --set train.baseline_episodes=2 --set dqn.learning_starts=200 >/dev/null) || fail "the two-node job failed"
run=$work/run
last=$(tail -n 1 "$run/eval.jsonl" 2>/dev/null | sed -n 's/^{"frames":\([0-9]*\).*/\1/p')
(( ${last:-0} >= frames )) || fail "no final evaluation (last at ${last:-none} frames)"
[[ -f "$run/logs/router-n$tag-1.log" && -f "$run/logs/router-n$tag-2.log" ]] || fail "not one router a node"
grep -q "worker 0: router tls/localhost" "$run/logs/launch.log" || fail "node 2's launcher did not start"
done_actors=$(cat "$run"/logs/actor-*.log | grep -c "actor done" || true)
[[ $done_actors -eq 6 ]] || fail "$done_actors of 6 actors on node 2 finished their work"
echo "slurm-two-nodes: sbatch --nodes=2: 6 actors on node 2 behind its own router, the learner on node 1; $frames frames trained and evaluated in $((SECONDS - t0)) s"
if [[ -n "${KEEP:-}" ]]; then echo "slurm-two-nodes: kept $work"; else rm -rf "$work"; fi
