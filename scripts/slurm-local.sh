#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for the sweep backend's tests and
# for trying `macca sweep --backend slurm` without a cluster. Every piece comes
# from Debian's packages (slurm-wlm, munge), installed with apt when missing.
#
#   scripts/slurm-local.sh start   # writes the configuration, starts munged, slurmctld, slurmd
#   scripts/slurm-local.sh env     # prints `export SLURM_CONF=...` for this cluster
#   scripts/slurm-local.sh stop    # stops what start started
#
# State lives in $MACCA_SLURM_DIR (default /tmp/macca-slurm): slurm.conf, the
# spool and state directories, logs, and the pids of the daemons it started.
set -euo pipefail

DIR="${MACCA_SLURM_DIR:-/tmp/macca-slurm}"
CONF="$DIR/slurm.conf"

need_packages() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sbatch >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    if ((${#missing[@]})); then
        echo "slurm-local: installing ${missing[*]} (apt)" >&2
        if [ "$(id -u)" -ne 0 ]; then
            echo "slurm-local: installing packages needs root (or install slurm-wlm and munge yourself)" >&2
            exit 2
        fi
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >"$DIR/apt.log" 2>&1 || {
            echo "slurm-local: apt-get install slurm-wlm munge failed; see $DIR/apt.log" >&2
            exit 2
        }
    fi
}

write_conf() {
    local host cpus mem
    host="$(hostname -s)"
    cpus="$(nproc)"
    mem="$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)"
    mkdir -p "$DIR/spool" "$DIR/state" "$DIR/log"
    cat >"$CONF" <<EOF
# One-node cluster written by scripts/slurm-local.sh
ClusterName=macca-local
SlurmctldHost=$host
SlurmUser=$(id -un)
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
KillWait=10
MinJobAge=300
Waittime=0
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF
}

start_munge() {
    if pgrep -x munged >/dev/null; then
        return
    fi
    mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
    if [ ! -s /etc/munge/munge.key ]; then
        if command -v mungekey >/dev/null; then
            mungekey --create --keyfile=/etc/munge/munge.key
        else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
        fi
    fi
    chmod 0400 /etc/munge/munge.key
    munged --force
    echo munged >"$DIR/started-munged"
}

wait_idle() {
    local host
    host="$(hostname -s)"
    for _ in $(seq 1 60); do
        if SLURM_CONF="$CONF" sinfo -h -n "$host" -o '%t' 2>/dev/null | grep -Eq '^(idle|mix|alloc)'; then
            return 0
        fi
        sleep 1
    done
    echo "slurm-local: the node did not come up within 60 s; see $DIR/log/" >&2
    exit 1
}

case "${1:-}" in
start)
    mkdir -p "$DIR"
    need_packages
    write_conf
    start_munge
    if ! pgrep -x slurmctld >/dev/null; then
        SLURM_CONF="$CONF" slurmctld -i -f "$CONF"
    fi
    if ! pgrep -x slurmd >/dev/null; then
        SLURM_CONF="$CONF" slurmd -f "$CONF"
    fi
    wait_idle
    echo "slurm-local: up; export SLURM_CONF=$CONF" >&2
    ;;
env)
    echo "export SLURM_CONF=$CONF"
    ;;
stop)
    for d in slurmd slurmctld; do
        if [ -s "$DIR/$d.pid" ]; then
            kill "$(cat "$DIR/$d.pid")" 2>/dev/null || true
        fi
    done
    if [ -f "$DIR/started-munged" ]; then
        pkill -x munged 2>/dev/null || true
        rm -f "$DIR/started-munged"
    fi
    echo "slurm-local: stopped" >&2
    ;;
*)
    echo "usage: scripts/slurm-local.sh start|env|stop" >&2
    exit 2
    ;;
esac
