#!/usr/bin/env bash
# Hosts in Linux network namespaces, one router each, the secure profile on. With HOSTS=2 (the
# default, and what the CI test runs): host A runs a router and the learner, host B, joined to A by
# a veth pair, a router, the three actors and the eval actor, on the G-GAT config (gold objects).
# HOSTS=3 adds host C, joined to A by another pair, with a router and two extractor replicas, and
# runs method `orla` (objects from the extractor service): it passes with LINK=quic and over plain
# TCP, and over TLS it fails more often than it passes, inside Zenoh's TLS link; two hosts pass
# over TLS, and over QUIC once the supervised learner restarts (deploy/README.md). The check cuts
# B's link for 20 s (actors lose the learner, and the extractor, pause, and carry on when they are
# back), then kills host A's router with SIGKILL and restarts it (every role reconnects; the
# learner and actors, supervised as launch.sh does, may give up and restart), with three hosts then kills one replica
# with SIGKILL (the other answers), and requires the run to finish with its final evaluation. It
# prints how long each phase took.
#
#   [KEEP=1] [HOSTS=2|3] [SECURE=0] [LINK=quic|tls] [ROUTER_KILLS=N] [EXTRACTOR=DIR] \
#     deploy/netns-check.sh [FRAMES]
#
# Routers run in a restart loop, as deploy/launch.sh supervises them (Zenoh's TLS link can abort
# the process holding it); the summary counts the exits the check did not cause. SECURE=0 runs
# plain TCP without keys, LINK=quic the secure profile over QUIC, to tell the links apart.
# (root; ORLA: the binary, default target/release/orla.) ROUTER_KILLS (default 1) repeats the
# router phase that many times, a stress of Zenoh's reconnection. EXTRACTOR is a Column-Balls extractor
# model; without it the check trains a tiny one first (120 expert and 130 detector steps, its detection
# threshold set to 0 so that every frame has objects: the check is of the network, not of the
# objects).
#
# Exit status: 0 the run survived; 1 it did not (the logs are kept and named); 77 not root or no
# `ip` (skipped, with a message).
set -euo pipefail

frames=${1:-60000}
hosts=${HOSTS:-2}
# SECURE=0: plain TCP and no keys instead of the secure profile (to tell Zenoh's TLS link apart
# from the rest when a run fails).
secure=${SECURE:-1}
[[ "$secure" == 0 || "$secure" == 1 ]] || { echo "netns-check: SECURE=$secure: expected 0 or 1" >&2; exit 2; }
# LINK: the secure profile's link, tls (TLS over TCP, the default) or quic (TLS 1.3 over UDP).
link=${LINK:-tls}
[[ "$link" == tls || "$link" == quic ]] || { echo "netns-check: LINK=$link: expected tls or quic" >&2; exit 2; }
router_kills=${ROUTER_KILLS:-1}
[[ "$router_kills" =~ ^[1-9][0-9]*$ ]] || { echo "netns-check: ROUTER_KILLS=$router_kills: expected a positive count" >&2; exit 2; }
[[ "$hosts" == 2 || "$hosts" == 3 ]] || { echo "netns-check: HOSTS=$hosts: expected 2 or 3" >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
orla=${ORLA:-$here/target/release/orla}
if [[ $(id -u) -ne 0 ]] || ! command -v ip >/dev/null; then
  echo "netns-check: SKIPPED: needs root and iproute2 (ip) to make network namespaces" >&2
  exit 77
fi
[[ -x "$orla" ]] || { echo "netns-check: no orla binary at $orla (cargo build --release, or set ORLA)" >&2; exit 2; }

tag=o$$
a=$tag-a; b=$tag-b; c=$tag-c
ip_a=10.77.$(( $$ % 250 )).1; ip_b=10.77.$(( $$ % 250 )).2
ip_ac=10.78.$(( $$ % 250 )).1; ip_c=10.78.$(( $$ % 250 )).2
work=$(mktemp -d /tmp/orla-netns-XXXXXX)
# The launchers' supervisor (it starts `pids`, which collects every background process here).
logs=$work launcher=netns-check
# shellcheck source=deploy/supervise.sh
source "$here/deploy/supervise.sh"
cleanup() {
  for p in "${pids[@]}"; do kill_supervised "$p"; wait "$p" 2>/dev/null || true; done
  for ns in "$a" "$b" "$c"; do ip netns del "$ns" 2>/dev/null || true; done
}
trap cleanup EXIT
# On failure, the last lines of every role's log go to stderr too, so that a CI log that keeps only
# the output shows what each process saw.
fail() {
  echo "netns-check: FAILED: $*; logs in $work" >&2
  trap - EXIT; cleanup
  for log in "$work"/*.log; do
    [[ -f "$log" ]] || continue
    echo "--- the last lines of $(basename "$log")" >&2
    grep -v '^\s*$' "$log" | tail -n 8 | cut -c1-240 >&2
  done
  exit 1
}

namespaces=("$a" "$b"); (( hosts == 3 )) && namespaces+=("$c")
for ns in "${namespaces[@]}"; do ip netns add "$ns"; ip -n "$ns" link set lo up; done
# veth_pair NS1 NAME1 IP1 NS2 NAME2 IP2: a cable between two hosts.
veth_pair() {
  ip link add "$2" type veth peer name "$5"
  ip link set "$2" netns "$1"; ip link set "$5" netns "$4"
  ip -n "$1" addr add "$3/24" dev "$2"; ip -n "$4" addr add "$6/24" dev "$5"
  ip -n "$1" link set "$2" up; ip -n "$4" link set "$5" up
}
veth_pair "$a" "va$tag" "$ip_a" "$b" "vb$tag" "$ip_b"
(( hosts == 3 )) && veth_pair "$a" "vac$tag" "$ip_ac" "$c" "vc$tag" "$ip_c"

model=${EXTRACTOR:-}
if (( hosts == 3 )) && [[ -z "$model" ]]; then
  t0=$SECONDS
  "$orla" extractor collect --domain column-balls --root "$work/extractor" --train-episodes 1 \
    --val-episodes 1 --max-frames 48 >"$work/extractor.log" 2>&1 || fail "the tiny extractor's frames"
  "$orla" extractor pipeline --domain column-balls --root "$work/extractor" --expert-steps 120 \
    --detector-steps 130 --channels 4,8,8,8 --agent-steps 200 >>"$work/extractor.log" 2>&1 || fail "the tiny extractor"
  model=$work/extractor/model
  sed -i 's/"score_threshold": *[0-9.]*/"score_threshold": 0.0/' "$model/detector.json"
  echo "netns-check: a tiny extractor trained in $((SECONDS - t0)) s"
fi
if (( hosts == 3 )); then
  [[ -f "$model/detector.json" || -f "$model/expert.json" ]] || fail "no extractor in $model"
  method=(--config "$here/configs/column-balls/orla-dqn.toml" --set "method.extractor=$model")
else
  method=(--config "$here/configs/column-balls/ggat-dqn.toml")
fi

router_hosts=(--router-host "$ip_a" --router-host "$ip_b")
(( hosts == 3 )) && router_hosts+=(--router-host "$ip_ac" --router-host "$ip_c")
if (( secure )); then
  "$orla" keys init "$work/keys" "${router_hosts[@]}" >/dev/null
  proto=$link; sec=(--secure "$work/keys")
else
  proto=tcp; sec=()
fi
run=netns-$$
common=("${method[@]}" --run-id "$run" "${sec[@]}"
  --set "train.frames=$frames" --set train.eval_every=20000 --set train.eval_episodes=2
  --set train.baseline_episodes=2 --set train.log_every=1000 --set train.checkpoint_every=10000
  --set distributed.final_eval_timeout_s=120)
in_ns() { local ns=$1 log=$2; shift 2; ip netns exec "$ns" "$@" >>"$work/$log" 2>&1 & pids+=($!); }
# Every router runs in a restart loop, as deploy/launch.sh supervises it: a router holds no state,
# and Zenoh 1.10's TLS link can abort the process that holds it (eclipse-zenoh/zenoh#2557,
# deploy/README.md). Each exit is logged; the summary counts those the check did not cause.
router_in_ns() {
  local ns=$1 log=$2; shift 2
  ( while :; do
      ip netns exec "$ns" "$@" >>"$work/$log" 2>&1 && rc=0 || rc=$?
      echo "netns-check: the router exited with status $rc: restarting it in 1 s" >>"$work/$log"
      sleep 1
    done ) &
  pids+=($!)
}
listen_a=(--listen "$proto/$ip_a:7447"); (( hosts == 3 )) && listen_a+=(--listen "$proto/$ip_ac:7447")
router_in_ns "$a" router-a.log "$orla" router "${sec[@]}" "${listen_a[@]}" --run-id "$run"
router_a_loop=$!
router_in_ns "$b" router-b.log "$orla" router "${sec[@]}" --listen "$proto/$ip_b:7447" --connect "$proto/$ip_a:7447" --run-id "$run"
replica_pids=()
if (( hosts == 3 )); then
  router_in_ns "$c" router-c.log "$orla" router "${sec[@]}" --listen "$proto/$ip_c:7447" --connect "$proto/$ip_ac:7447" --run-id "$run"
  for id in 0 1; do
    in_ns "$c" "extractor-$id.log" "$orla" extractor serve --model "$model" --id "$id" "${common[@]}" \
      --connect "$proto/$ip_c:7447"
    replica_pids+=($!)
  done
fi
# The learner, the actors and the eval actor run supervised as deploy/launch.sh runs them (the
# extractor replicas do not, so that the replica kill below leaves one): restarted when they exit
# with an error (Zenoh's TLS link can abort a process), and with a give-up time, so that a role
# left without a router (Zenoh over QUIC can keep a dead router's session: deploy/README.md)
# stops, the learner after a checkpoint that its restart (--resume) continues from. The give-up
# is launch.sh's 90 s: a shorter one fires during the link cut too, where the learner's session
# is also left without a link until its blocked sends give up (60 s) and then comes back by
# itself, and a restart there only adds time.
give_up=90
learner_flags=("${common[@]}")
learner_flags=("${learner_flags[@]:2}")  # less the method's --config: --resume takes the run's own
learner_cmd() {
  if [[ -f "$work/run/checkpoints/latest" ]]; then
    exec ip netns exec "$a" "$orla" learner --resume "$work/run" "${learner_flags[@]}" \
      --connect "$proto/$ip_a:7447" --exit-alone-after "$give_up"
  else
    exec ip netns exec "$a" "$orla" learner "${common[@]}" --run-dir "$work/run" \
      --connect "$proto/$ip_a:7447" --exit-alone-after "$give_up"
  fi
}
supervise learner "$work/learner.log" -1 learner_cmd
learner_pid=${pids[-1]}
for i in 0 1 2; do
  supervise "actor $i" "$work/actor-$i.log" -1 ip netns exec "$b" "$orla" actor "${common[@]}" --instance "$i" \
    --connect "$proto/$ip_b:7447" --exit-alone-after "$give_up"
done
supervise "eval actor" "$work/eval.log" -1 ip netns exec "$b" "$orla" actor "${common[@]}" --eval \
  --connect "$proto/$ip_b:7447" --exit-alone-after "$give_up"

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
view=$(ip netns exec "$b" "$orla" watch --once --run-id "$run" "${sec[@]}" --connect "$proto/$ip_b:7447" 2>>"$work/watch.log") \
  || fail "orla watch saw no learner"
[[ $(grep -c "^  router .*routers [0-9a-f]\{8\}" <<<"$view") -eq "$hosts" ]] || fail "the watcher did not see $hosts linked routers: $view"
echo "netns-check: the watcher sees the $hosts routers linked: $(grep "^  router" <<<"$view" | tr -s ' ' | paste -sd ';')"

ip -n "$b" link set "vb$tag" down
at_cut=$(frames_now); sleep 20
ip -n "$b" link set "vb$tag" up
t_back=$(wait_frames $(( at_cut + 3000 )) 120)
echo "netns-check: host B's link down 20 s at $at_cut frames; training again (+3,000 frames) ${t_back} s after it came back"

for (( kill = 1; kill <= router_kills; kill++ )); do
  before=$(frames_now)
  router_a_pid=$(pgrep -P "$router_a_loop" | head -n 1)
  [[ -n "$router_a_pid" ]] || fail "host A's router is not running"
  kill -KILL "$router_a_pid" 2>/dev/null || true  # its loop starts it again 1 s later
  # Time for a learner restart too: its give-up, up to 60 s of blocked sends before it exits.
  t_router=$(wait_frames $(( before + 3000 )) $(( 120 + give_up + 60 )))
  echo "netns-check: host A's router killed at $before frames and restarted; training again (+3,000 frames) ${t_router} s later"
done

if (( hosts == 3 )); then
  before=$(frames_now)
  { kill -KILL "${replica_pids[0]}" && wait "${replica_pids[0]}"; } 2>/dev/null || true
  t_replica=$(wait_frames $(( before + 3000 )) 120)
  echo "netns-check: extractor replica 0 on host C killed at $before frames; +3,000 frames through replica 1 ${t_replica} s later"
fi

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
exits=$(cat "$work"/router-*.log | grep -c "^netns-check: the router exited" || true)
echo "netns-check: routers that exited without being killed by the check: $(( exits - router_kills ))"
for role in learner actor "eval actor"; do
  restarts=$(cat "$work/launch.log" 2>/dev/null | grep -c "^netns-check: $role [0-9]* *exited" || true)
  echo "netns-check: $role restarts: $restarts"
done
trap - EXIT; cleanup
if [[ -n "${KEEP:-}" ]]; then echo "netns-check: kept $work"; else rm -rf "$work"; fi
