# Shell functions the launchers share (deploy/launch.sh, deploy/slurm/): a role under a supervisor
# that restarts it with backoff, a bounded stop of every supervised role, and a free-port probe. Source it after
# setting `logs` (the directory of the run's logs); `pids` collects the supervisors.
# shellcheck shell=bash

say() { echo "${launcher:-launch.sh}: $*" | tee -a "$logs/launch.log" >&2; }

# port_taken P: whether something on this machine listens on port P: a TCP listener answers a
# connect; a UDP one (a QUIC router) shows only in `ss`.
port_taken() {
  (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null && return 0
  command -v ss >/dev/null && [[ -n $(ss -Hlun "sport = :$1" 2>/dev/null) ]]
}

# supervise NAME LOG MAX_RESTARTS CMD...: run CMD (appending to LOG) in the background and start
# it again, with backoff, whenever it exits non-zero, at most MAX_RESTARTS times in a row
# (-1: always). CMD must be the process itself (a function must `exec` it), so that SIGTERM and
# SIGKILL reach it. The supervisor exits with CMD's status once CMD exits 0, it gives up, or it is
# told to stop (SIGTERM, passed on to CMD).
pids=()
supervise() {
  local name=$1 log=$2 max=$3; shift 3
  (
    child=0; stopping=0; backoff=1; restarts=0
    trap 'stopping=1; [[ $child -gt 0 ]] && kill -TERM "$child" 2>/dev/null' TERM INT
    while :; do
      started=$SECONDS
      "$@" >>"$log" 2>&1 & child=$!
      rc=0; wait "$child" || rc=$?
      while kill -0 "$child" 2>/dev/null; do rc=0; wait "$child" || rc=$?; done
      [[ $stopping -eq 1 || $rc -eq 0 ]] && exit "$rc"
      (( SECONDS - started >= 60 )) && { backoff=1; restarts=0; }
      if [[ $max -ge 0 && $restarts -ge $max ]]; then
        say "$name exited with status $rc: not restarted"
        exit "$rc"
      fi
      restarts=$((restarts + 1))
      say "$name exited with status $rc: restart $restarts in ${backoff} s"
      sleep "$backoff" & wait $! || true
      [[ $stopping -eq 1 ]] && exit "$rc"
      backoff=$((backoff * 2 > 30 ? 30 : backoff * 2))
    done
  ) &
  pids+=($!)
}

stop() {
  trap - INT TERM
  echo "${launcher:-launch.sh}: stopping ${#pids[@]} processes" >&2
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  # Bounded: anything still up after 30 s is killed, supervisors and their children.
  for _ in $(seq 300); do
    alive=0; for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    [[ $alive -eq 0 ]] && break; sleep 0.1
  done
  for p in "${pids[@]}"; do kill_supervised "$p"; done
}

# kill_supervised P: SIGKILL the supervisor P and its child. The supervisor is frozen first, so
# that the child's death cannot make it start another one that would outlive it.
kill_supervised() {
  kill -STOP "$1" 2>/dev/null || return 0
  pkill -KILL -P "$1" 2>/dev/null || true
  kill -KILL "$1" 2>/dev/null || true
}
