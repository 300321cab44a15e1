#!/usr/bin/env bash
# Two hosts in Linux network namespaces, joined by a veth pair, one router each, the secure
# profile on: host A runs a router and the learner, host B a router, the three actors and the eval
# actor. The check cuts B's link for 20 s (actors lose the learner, pause, and carry on when it is
# back), then kills host A's router with SIGKILL and restarts it (every role reconnects), and
# requires the run to finish with its final evaluation. It prints how long each phase took.
#
#   [KEEP=1] deploy/netns-check.sh [FRAMES]      (root; ORLA: the binary, default target/release/orla)
#
# Exit status: 0 the run survived; 1 it did not (the logs are kept and named); 77 not root or no
# `ip` (skipped, with a message).
set -euo pipefail

frames=${1:-60000}
here=$(cd "$(dirname "$0")/.." && pwd)
orla=${ORLA:-$here/target/release/orla}
if [[ $(id -u) -ne 0 ]] || ! command -v ip >/dev/null; then
  echo "netns-check: SKIPPED: needs root and iproute2 (ip) to make network namespaces" >&2
  exit 77
fi
[[ -x "$orla" ]] || { echo "netns-check: no orla binary at $orla (cargo build --release, or set ORLA)" >&2; exit 2; }

tag=o$$
a=$tag-a; b=$tag-b
ip_a=10.77.$(( $$ % 250 )).1; ip_b=10.77.$(( $$ % 250 )).2
work=$(mktemp -d /tmp/orla-netns-XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do { kill -KILL "$p" && wait "$p"; } 2>/dev/null || true; done
  ip netns del "$a" 2>/dev/null || true
  ip netns del "$b" 2>/dev/null || true
}
trap cleanup EXIT
fail() { echo "netns-check: FAILED: $*; logs in $work" >&2; trap - EXIT; cleanup; exit 1; }

ip netns add "$a"; ip netns add "$b"
ip link add "va$tag" type veth peer name "vb$tag"
ip link set "va$tag" netns "$a"; ip link set "vb$tag" netns "$b"
ip -n "$a" addr add "$ip_a/24" dev "va$tag"; ip -n "$b" addr add "$ip_b/24" dev "vb$tag"
for ns in "$a" "$b"; do ip -n "$ns" link set lo up; done
ip -n "$a" link set "va$tag" up; ip -n "$b" link set "vb$tag" up

"$orla" keys init "$work/keys" --router-host "$ip_a" --router-host "$ip_b" >/dev/null
run=netns-$$
common=(--config "$here/configs/column-balls/ggat-dqn.toml" --run-id "$run" --secure "$work/keys"
  --set "train.frames=$frames" --set train.eval_every=20000 --set train.eval_episodes=2
  --set train.baseline_episodes=2 --set train.log_every=1000 --set train.checkpoint_every=10000
  --set distributed.final_eval_timeout_s=120)
in_ns() { local ns=$1 log=$2; shift 2; ip netns exec "$ns" "$@" >>"$work/$log" 2>&1 & pids+=($!); }
router_a() { in_ns "$a" router-a.log "$orla" router --secure "$work/keys" --listen "tls/$ip_a:7447" --run-id "$run"; router_a_pid=$!; }

router_a
in_ns "$b" router-b.log "$orla" router --secure "$work/keys" --listen "tls/$ip_b:7447" --connect "tls/$ip_a:7447" --run-id "$run"
in_ns "$a" learner.log "$orla" learner "${common[@]}" --run-dir "$work/run" --connect "tls/$ip_a:7447"
learner_pid=$!
for i in 0 1 2; do
  in_ns "$b" "actor-$i.log" "$orla" actor "${common[@]}" --instance "$i" --connect "tls/$ip_b:7447"
done
in_ns "$b" eval.log "$orla" actor "${common[@]}" --eval --connect "tls/$ip_b:7447"

frames_now() { tail -n 1 "$work/run/metrics.jsonl" 2>/dev/null | sed -n 's/^{"frames":\([0-9]*\).*/\1/p'; }
# wait_frames N LIMIT_S: until the run has N frames; the seconds it took.
wait_frames() {
  local want=$1 limit=$2 t0=$SECONDS
  while :; do
    local f; f=$(frames_now); f=${f:-0}
    (( f >= want )) && { echo $((SECONDS - t0)); return 0; }
    (( SECONDS - t0 > limit )) && fail "the run stayed at $f frames, waiting for $want"
    kill -0 "$learner_pid" 2>/dev/null || fail "the learner exited at $f frames"
    sleep 0.5
  done
}

t_start=$(wait_frames 5000 120)
echo "netns-check: training across the hosts: 5,000 frames after ${t_start} s"
# A watcher on host B sees both routers, each with a link to the other.
view=$(ip netns exec "$b" "$orla" watch --once --run-id "$run" --secure "$work/keys" --connect "tls/$ip_b:7447" 2>>"$work/watch.log") \
  || fail "orla watch saw no learner"
[[ $(grep -c "^  router .*routers [0-9a-f]\{8\} (tls/" <<<"$view") -eq 2 ]] || fail "the watcher did not see two linked routers: $view"
echo "netns-check: the watcher sees both routers linked: $(grep "^  router" <<<"$view" | tr -s ' ' | paste -sd ';')"

ip -n "$b" link set "vb$tag" down
at_cut=$(frames_now); sleep 20
ip -n "$b" link set "vb$tag" up
t_back=$(wait_frames $(( at_cut + 3000 )) 120)
echo "netns-check: host B's link down 20 s at $at_cut frames; training again (+3,000 frames) ${t_back} s after it came back"

before=$(frames_now)
{ kill -KILL "$router_a_pid" && wait "$router_a_pid"; } 2>/dev/null || true
sleep 1; router_a
t_router=$(wait_frames $(( before + 3000 )) 120)
echo "netns-check: host A's router killed at $before frames and restarted; training again (+3,000 frames) ${t_router} s later"

t0=$SECONDS
while kill -0 "$learner_pid" 2>/dev/null; do
  (( SECONDS - t0 > 300 )) && fail "the learner did not finish"
  sleep 1
done
wait "$learner_pid" || fail "the learner exited with an error"
finals=$(grep -c "\"frames\":$frames\|\"frames\":$(( frames + 1 ))" "$work/run/eval.jsonl" || true)
last=$(tail -n 1 "$work/run/eval.jsonl" | sed -n 's/^{"frames":\([0-9]*\).*/\1/p')
(( ${last:-0} >= frames )) || fail "no final evaluation (last eval at ${last:-none} frames)"
echo "netns-check: the run finished ($(frames_now) frames) with its final evaluation, $((SECONDS - t0)) s after the router restart phase"
if [[ -n "${KEEP:-}" ]]; then echo "netns-check: kept $work"; else rm -rf "$work"; fi
