# Shell functions of the Slurm checks (check.sh, check-two-nodes.sh): a throwaway Slurm cluster in
# a scratch directory `work` with its own munged (fresh key, private socket, so a system munged is
# left alone) and a generated slurm.conf. Source it after setting `work`; `daemons` collects the
# daemons' pids for `stop_cluster`.
# shellcheck shell=bash

daemons=()

# start_munge: munged on $work/munge/munge.socket; non-zero if no key could be made.
start_munge() {
  mkdir -p "$work/munge" "$work/state" "$work/conf"
  chmod 700 "$work/munge"
  mungekey --create --keyfile="$work/munge/munge.key" 2>/dev/null || return 1
  munged --foreground --force --key-file="$work/munge/munge.key" --socket="$work/munge/munge.socket" \
    --pid-file="$work/munge/munged.pid" --log-file="$work/munged.log" --seed-file="$work/munge/seed" \
    >>"$work/munged.log" 2>&1 &
  daemons+=($!)
  for _ in $(seq 50); do [[ -S "$work/munge/munge.socket" ]] && return 0; sleep 0.1; done
  return 1
}

# write_slurm_conf NAME CONTROLLER CTL_PORT NODE_PORT NODE_LINES...: $work/conf/slurm.conf for
# cluster NAME whose controller is CONTROLLER (`host(address)`), one partition of every node
# (each NODE_LINE a `NodeName=... NodeAddr=...` line); exports SLURM_CONF.
write_slurm_conf() {
  local name=$1 controller=$2 ctl_port=$3 node_port=$4; shift 4
  local nodes=() line
  for line in "$@"; do nodes+=("$(sed 's/^NodeName=\([^ ]*\).*/\1/' <<<"$line")"); done
  {
    cat <<CONF
ClusterName=$name
SlurmctldHost=$controller
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$work/munge/munge.socket
SlurmctldPort=$ctl_port
SlurmdPort=$node_port
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool-%n
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd-%n.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd-%n.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
KillWait=30
CONF
    printf '%s State=UNKNOWN\n' "$@"
    echo "PartitionName=check Nodes=$(IFS=,; echo "${nodes[*]}") Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE"
  } >"$work/conf/slurm.conf"
  export SLURM_CONF=$work/conf/slurm.conf
}

# This machine's resources as slurmd sees them (`CPUs=... RealMemory=...`), for a NodeName line.
node_resources() { slurmd -C | head -n 1 | sed 's/^NodeName=[^ ]* //; s/ UpTime.*//'; }

# wait_nodes N LIMIT_S: until N nodes are idle or mixed; non-zero after LIMIT_S seconds.
wait_nodes() {
  local want=$1 limit=$2 t0=$SECONDS
  until [[ $(sinfo -h -N -o '%T' 2>/dev/null | grep -Ec '^(idle|mixed|allocated)') -ge $want ]]; do
    (( SECONDS - t0 > limit )) && return 1
    sleep 0.5
  done
}

# stop_cluster: cancel every job, then stop the daemons (SIGTERM, SIGKILL a second later).
stop_cluster() {
  [[ -f "$work/conf/slurm.conf" ]] && SLURM_CONF=$work/conf/slurm.conf scancel --quiet --user=root 2>/dev/null || true
  local p
  for p in "${daemons[@]}"; do { kill -TERM "$p" && sleep 1 && kill -KILL "$p"; } 2>/dev/null || true; done
  for p in "${daemons[@]}"; do wait "$p" 2>/dev/null || true; done
}
