#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for the tests of scripts/sweep.sh --slurm.
#
#   scripts/local_slurm.sh start|stop|env
#
# start installs Debian's slurm-wlm and munge if they are missing (apt-get, as root), then runs
# munged, slurmctld and slurmd with a minimal configuration under $LOCAL_SLURM_DIR (default
# /tmp/bae-local-slurm): one node of this host's CPUs, one partition, process tracking by
# /proc (proctrack/linuxproc), no task plugin, no accounting (finished jobs are listed in
# jobcomp.txt there). It waits until the node is idle. A site's own /etc/slurm is not touched:
# commands find this cluster through SLURM_CONF, which `env` prints as a line to eval.
# stop ends every daemon start began and leaves the folder (its logs) in place.
set -euo pipefail

dir=${LOCAL_SLURM_DIR:-/tmp/bae-local-slurm}
conf=$dir/slurm.conf
die() { echo "local_slurm.sh: error: $*" >&2; exit 2; }

install_packages() {
  command -v slurmctld > /dev/null && command -v munged > /dev/null && return
  touch "$dir/installed"  # a munged the packages' scripts start is ours to stop too
  [ "$(id -u)" = 0 ] || die "slurm-wlm and munge are missing; installing them needs root"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q slurm-wlm munge > "$dir/apt.log" 2>&1 \
    || { apt-get update -q >> "$dir/apt.log" 2>&1 && apt-get install -y -q slurm-wlm munge >> "$dir/apt.log" 2>&1; } \
    || die "apt-get could not install slurm-wlm and munge (see $dir/apt.log)"
}

write_config() {
  local host cpus
  host=$(hostname -s); cpus=$(nproc)
  mkdir -p "$dir/spool/ctld" "$dir/spool/d" "$dir/log"
  cat > "$conf" <<EOF
ClusterName=local
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=6917
SlurmdPort=6918
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/jobcomp.txt
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
MinJobAge=10
KillWait=30
StateSaveLocation=$dir/spool/ctld
SlurmdSpoolDir=$dir/spool/d
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

start() {
  mkdir -p "$dir"
  install_packages
  write_config
  if pgrep -x munged > /dev/null; then
    [ -e "$dir/installed" ] && touch "$dir/started-munged"
  else
    [ -s /etc/munge/munge.key ] || { mungekey --create 2> /dev/null || /usr/sbin/create-munge-key -f; }
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge /etc/munge /etc/munge/munge.key
    chmod 0700 /etc/munge; chmod 0400 /etc/munge/munge.key; chmod 0755 /run/munge
    runuser -u munge -- /usr/sbin/munged
    touch "$dir/started-munged"
  fi
  SLURM_CONF=$conf slurmctld -f "$conf"
  SLURM_CONF=$conf slurmd -f "$conf"
  for _ in $(seq 60); do
    state=$(SLURM_CONF=$conf sinfo -h -o %T 2> /dev/null || true)
    [ "$state" = idle ] && { echo "local Slurm is up: eval \"\$($0 env)\" to use it"; return; }
    sleep 1
  done
  die "the node did not come up idle (sinfo: '${state:-nothing}'); see $dir/log"
}

stop_pid() {
  local file=$1 pid
  [ -s "$file" ] || return 0
  pid=$(cat "$file")
  kill "$pid" 2> /dev/null || return 0
  for _ in $(seq 50); do kill -0 "$pid" 2> /dev/null || return 0; sleep 0.1; done
  kill -9 "$pid" 2> /dev/null || true
}

stop() {
  stop_pid "$dir/slurmd.pid"
  stop_pid "$dir/slurmctld.pid"
  if [ -e "$dir/started-munged" ]; then
    pkill -x munged || true
    for _ in $(seq 50); do pgrep -x munged > /dev/null || break; sleep 0.1; done
    rm -f "$dir/started-munged" "$dir/installed"
  fi
  echo "local Slurm stopped (logs in $dir/log)"
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  env) echo "export SLURM_CONF=$conf" ;;
  -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//' ;;
  *) die "${1:+unknown command '$1': }choose start, stop or env (see --help)" ;;
esac
