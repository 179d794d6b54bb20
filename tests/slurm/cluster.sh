#!/bin/bash
# A throw-away single-node Slurm cluster for the integration tests: munged, a MariaDB server for
# the accounting database, slurmdbd, slurmctld and slurmd on this machine. Every file (configs,
# key, database, state, spool, logs, sockets) lives under one directory and the ports are picked
# free at start, so nothing in /etc or /var is used or changed and nothing is left running after
# `stop`. No cgroups (proctrack/linuxproc, task/none).
#
#   cluster.sh start DIR   writes DIR/slurm.conf, starts the daemons, waits for the node to be idle
#   cluster.sh stop DIR    cancels what is left, stops the daemons and waits until they are gone
#
# Clients need SLURM_CONF=DIR/slurm.conf (it names the private munge socket too).
# Needs root (slurmd runs jobs as the submitting user) and the Debian packages slurmctld, slurmd,
# slurmdbd, slurm-client, munge and mariadb-server.
set -euo pipefail

cmd=${1:?usage: cluster.sh start|stop DIR}
dir=${2:?usage: cluster.sh start|stop DIR}
dir=$(realpath -m "$dir")
export SLURM_CONF=$dir/slurm.conf

log() { echo "cluster.sh: $*" >&2; }

wait_for() { # SECONDS DESCRIPTION COMMAND...
  local limit=$1 what=$2; shift 2
  local end=$((SECONDS + limit))
  until "$@" >/dev/null 2>&1; do
    if [ "$SECONDS" -ge "$end" ]; then log "timed out waiting for $what"; return 1; fi
    sleep 0.2
  done
}

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# The pid in FILE if that process is alive.
live_pid() {
  local p
  p=$(cat "$1" 2>/dev/null) || return 1
  [ -n "$p" ] && kill -0 "$p" 2>/dev/null && echo "$p"
}

stop_pid() { # PIDFILE NAME
  local p
  p=$(live_pid "$1") || return 0
  kill -TERM "$p" 2>/dev/null || true
  if ! wait_for 20 "$2 (pid $p) to exit" bash -c "! kill -0 $p"; then
    kill -KILL "$p" 2>/dev/null || true
  fi
}

start() {
  for tool in munged mungekey mariadb-install-db mariadbd slurmdbd slurmctld slurmd sbatch scontrol sacct; do
    command -v "$tool" >/dev/null || { log "$tool not found (apt-get install slurmctld slurmd slurmdbd slurm-client munge mariadb-server)"; exit 1; }
  done
  [ "$(id -u)" = 0 ] || { log "must run as root (slurmd starts jobs as their user)"; exit 1; }
  mkdir -p "$dir"/{munge,run,state,spool,log,db}
  # munged insists: a private key dir, a socket dir everyone may enter.
  chmod 755 "$dir" "$dir/run"
  chmod 700 "$dir/munge"
  mungekey --create --keyfile="$dir/munge/munge.key" --force
  chmod 600 "$dir/munge/munge.key"
  munged --key-file="$dir/munge/munge.key" --socket="$dir/run/munge.socket" \
    --pid-file="$dir/munge/munged.pid" --log-file="$dir/log/munged.log" \
    --seed-file="$dir/munge/munged.seed"
  wait_for 10 munged test -S "$dir/run/munge.socket"

  # The accounting database: a private MariaDB on a unix socket only; root (the user slurmdbd
  # runs as) logs in through the socket's peer credentials.
  mariadb-install-db --no-defaults --datadir="$dir/db" --user=root --skip-test-db \
    --auth-root-authentication-method=socket >"$dir/log/mariadb-install.log" 2>&1
  export MYSQL_UNIX_PORT=$dir/run/mysqld.sock
  mariadbd --no-defaults --datadir="$dir/db" --user=root --skip-networking \
    --socket="$MYSQL_UNIX_PORT" --pid-file="$dir/mariadbd.pid" --log-error="$dir/log/mariadbd.log" \
    --innodb-buffer-pool-size=32M >/dev/null 2>&1 &
  wait_for 30 mariadbd test -S "$MYSQL_UNIX_PORT"

  local node ctld_port slurmd_port dbd_port cpus
  node=$(hostname -s)
  ctld_port=$(free_port)
  slurmd_port=$(free_port)
  dbd_port=$(free_port)
  cpus=$(nproc)
  cat > "$dir/slurmdbd.conf" <<CONF
AuthType=auth/munge
AuthInfo=socket=$dir/run/munge.socket
DbdHost=localhost
DbdAddr=127.0.0.1
DbdPort=$dbd_port
SlurmUser=root
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=root
StorageLoc=psctest_acct
LogFile=$dir/log/slurmdbd.log
PidFile=$dir/slurmdbd.pid
CONF
  chmod 600 "$dir/slurmdbd.conf"
  # slurmdbd reads slurmdbd.conf from the directory of $SLURM_CONF.
  slurmdbd
  wait_for 30 slurmdbd bash -c "exec 3<>/dev/tcp/127.0.0.1/$dbd_port"
  cat > "$dir/slurm.conf" <<CONF
ClusterName=psctest
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
# cred_expire also sets how long a requeued job waits before it may start again (default 120 s).
AuthInfo=socket=$dir/run/munge.socket,cred_expire=10
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$dbd_port
# For slurmdbd connections this names the munge socket (else the system's default one is used).
AccountingStoragePass=$dir/run/munge.socket
SchedulerType=sched/builtin
# The main scheduling loop every second (default 60 s): requeued jobs start as soon as allowed.
SchedulerParameters=sched_interval=1
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
KillWait=20
MinJobAge=600
NodeName=psctest NodeHostname=$node NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=1000 State=UNKNOWN
PartitionName=debug Nodes=psctest Default=YES MaxTime=INFINITE State=UP
CONF
  slurmctld -f "$SLURM_CONF"
  wait_for 20 slurmctld scontrol ping
  slurmd -f "$SLURM_CONF" -N psctest
  wait_for 30 "node psctest to be idle" bash -c 'sinfo -h -n psctest -o %T | grep -qx idle'
  wait_for 30 "the cluster in the accounting database" bash -c 'sacctmgr -n -P list cluster format=cluster | grep -qx psctest'
  log "up: $dir/slurm.conf (slurmctld :$ctld_port, slurmd :$slurmd_port, slurmdbd :$dbd_port, $cpus CPUs)"
}

stop() {
  if [ -f "$SLURM_CONF" ] && live_pid "$dir/slurmctld.pid" >/dev/null; then
    scancel --full --quiet --user="$(id -un)" 2>/dev/null || true
    wait_for 30 "jobs to end" bash -c '[ -z "$(squeue -h -o %i -t PD,R,CG,S)" ]' || true
  fi
  stop_pid "$dir/slurmd.pid" slurmd
  stop_pid "$dir/slurmctld.pid" slurmctld
  # Job step daemons of this node (their spool dir is ours) must not outlive the cluster.
  local p
  for p in $(pgrep -f "^slurmstepd: \[" || true); do
    if grep -qs "$dir" "/proc/$p/environ" 2>/dev/null; then kill -KILL "$p" 2>/dev/null || true; fi
  done
  stop_pid "$dir/slurmdbd.pid" slurmdbd
  stop_pid "$dir/mariadbd.pid" mariadbd
  stop_pid "$dir/munge/munged.pid" munged
  log "stopped ($dir)"
}

case $cmd in
  start) start ;;
  stop) stop ;;
  *) log "unknown command $cmd"; exit 2 ;;
esac
