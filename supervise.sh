#!/usr/bin/env bash
# Runs the system: a stall probe and the recorder, then plant-sim, daemon and mocap-bridge on one
# scenario, each started only once the previous one is ready (its own publisher is up), watched,
# restarted per the scenario's policy, and stopped in reverse order on Ctrl-C, SIGTERM, the end
# of --duration, or any failure of this script. Writes RUN_DIR/summary.json, RUN_DIR/run.mcap
# (every message; open it in Foxglove or PlotJuggler) and the plots rendered from it.
#
#   ./supervise.sh [--scenario FILE] [--duration SECONDS] [--run-dir DIR] [--live]
#
# --live: the recorder also serves every channel on a Foxglove WebSocket (ws://127.0.0.1:8765 by
# default, `[recorder]` in the scenario). A recorder that dies does not stop the run.
#
# Each process logs to RUN_DIR/<name>.log (RUST_LOG filters). ROBOT_IPC_NAMESPACE selects the
# iceoryx2 namespace (default "robot"), so two systems on one host do not see each other; one
# supervisor at a time per namespace. RUN_DIR must be new or empty (default: a new runs/<time>-XXXX).
set -euo pipefail

cd "$(dirname "$0")"
scenario=scenarios/paper-experiment.toml
duration=""
run_dir=""
live=""
while [ $# -gt 0 ]; do
  case "$1" in
    --live) live="--live"; shift ;;
    --scenario) scenario="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --run-dir) run_dir="$2"; shift 2 ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "supervise.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
if [ -n "$duration" ] && ! [[ "$duration" =~ ^[0-9]+([.][0-9]+)?$ ]]; then
  echo "supervise.sh: --duration must be a number of seconds, got '$duration'" >&2; exit 2
fi

# A closed stdout (`| tee` killed by the same Ctrl-C) must not stop the stopping.
log() { echo "[supervise $(date +%H:%M:%S)] $*" 2>/dev/null || true; }

# Only what the run needs (not the benchmarks' dependencies), with cargo's progress shown: the
# first build takes a few minutes.
# ROBOT_PREBUILT=1: the binaries are built already (the tests build the workspace once).
if [ "${ROBOT_PREBUILT:-}" != 1 ]; then
  log "building (the first build takes a few minutes)"
  cargo build --release -p plant-sim -p actuator -p daemon -p mocap-bridge -p recorder -p tools -p stall-probe
fi
bin=target/release
tool=$bin/robot-tool

# The scenario is validated before anything starts; its policies drive the watch loop.
policies=$("$tool" policies --scenario "$scenario")
policy() { awk -v k="$1" '$1 == k { print $2 }' <<<"$policies"; }
max_restarts=$(policy max_restarts)
ready_timeout=$(policy ready_timeout_s)
probe_priority=$(policy stall_probe_priority)

if [ -n "$run_dir" ] && [ -e "$run_dir" ] && [ -n "$(ls -A "$run_dir")" ]; then
  echo "supervise.sh: run directory $run_dir is not empty (its reports would mix with this run's)" >&2
  exit 2
fi

export ROBOT_IPC_NAMESPACE=${ROBOT_IPC_NAMESPACE:-robot}
# This run's pairing token: the plant obeys only the daemon started here, the daemon listens
# only to the bridge and plant started here (ipc-types/src/services.rs).
ROBOT_PAIRING_TOKEN=$(od -An -N8 -tx8 /dev/urandom | tr -d ' ')
export ROBOT_PAIRING_TOKEN
# The processes stop (SIGTERM) if this script dies without its trap (SIGKILL).
export ROBOT_STOP_WITH_PARENT=1
# One supervisor per namespace: a second one would fight the first over its processes.
lock="${TMPDIR:-/tmp}/robot-supervise-$ROBOT_IPC_NAMESPACE.lock"
# The lock file is removed at the end; a supervisor that opened it just before is told by the
# inode check that its lock is on a removed file, and refuses like the second one.
exec 9>"$lock"
if ! flock -n 9 || [ "$(stat -L -c %i /proc/$$/fd/9)" != "$(stat -c %i "$lock" 2>/dev/null)" ]; then
  echo "supervise.sh: another supervisor is running in namespace '$ROBOT_IPC_NAMESPACE' ($lock)" >&2
  exit 2
fi

if [ -n "$run_dir" ]; then
  mkdir -p "$run_dir"
else
  mkdir -p runs
  run_dir=$(mktemp -d "runs/$(date +%Y%m%d-%H%M%S)-XXXX")
fi
log "scenario $scenario, run directory $run_dir, namespace $ROBOT_IPC_NAMESPACE"

# Whatever a previously killed run left behind goes through iceoryx2's dead-node API.
"$tool" cleanup >>"$run_dir/supervisor.log"

# With `mocap.vrpn.simulated_server`, a stand-in for the lab's motion capture serves the plant's
# truth over VRPN (ready once its log says it listens); the bridge reads it like a real server.
# Behind the commands: the simulated plant, or the actuator process on an ODrive; with
# `hardware.odrive.emulated`, the emulator first (the robot behind a pseudo-terminal).
# The recorder first, so it sees every message, and stopped last, so it sees the final ones.
names=()
if [ "$(policy recorder_enabled)" = 1 ]; then
  names+=(recorder)
elif [ -n "$live" ]; then
  log "--live ignored: the scenario sets recorder.enabled = false"
fi
case "$(policy hardware)" in
  sim) names+=(plant-sim) ;;
  odrive-emulated) names+=(odrive-emulator actuator) ;;
  odrive) names+=(actuator) ;;
esac
[ "$(policy vrpn_sim_server)" = 1 ] && names+=(vrpn-sim-server)
names+=(daemon mocap-bridge)
pty="$run_dir/odrive.pty"
device_arg=""
[ "$(policy hardware)" = odrive-emulated ] && device_arg="--device $pty"
declare -A pid status restarts ready_topic command
ready_topic=([recorder]="log:recording to" [plant-sim]=truth [odrive-emulator]=truth [actuator]=feedback [vrpn-sim-server]="log:listening on"
  [daemon]=command [mocap-bridge]=pose)
command=(
  [recorder]="$bin/recorder --scenario $scenario --run-dir $run_dir $live"
  [plant-sim]="$bin/plant-sim run --scenario $scenario --run-dir $run_dir"
  [odrive-emulator]="$bin/plant-sim odrive-emulator --scenario $scenario --run-dir $run_dir --link $pty"
  [actuator]="$bin/actuator --scenario $scenario --run-dir $run_dir $device_arg"
  [vrpn-sim-server]="$bin/vrpn-sim-server --scenario $scenario --run-dir $run_dir"
  [daemon]="$bin/daemon --scenario $scenario --run-dir $run_dir"
  [mocap-bridge]="$bin/mocap-bridge --scenario $scenario --run-dir $run_dir"
)
for n in "${names[@]}"; do restarts[$n]=0; done
probe_pid=""

stopping=0
on_signal() {
  if [ "$stopping" = 1 ]; then log "already stopping"; fi
  stopping=1
}
trap on_signal INT TERM HUP

# Whether a process is ready: its own publisher is up, or its log says what it waits for.
ready() {
  local topic=${ready_topic[$1]}
  if [[ "$topic" == log:* ]]; then
    grep -q "${topic#log:}" "$run_dir/$1.log" 2>/dev/null || { sleep 0.2; return 1; }
  else
    "$tool" wait-ready "$topic" --timeout 0.2 2>/dev/null
  fi
}

# Starts a process in its own session (a terminal's Ctrl-C reaches only this script, which then
# stops the processes in order) and waits until its own publisher is up.
start() {
  local n=$1
  # shellcheck disable=SC2086
  setsid ${command[$n]} >>"$run_dir/$n.log" 2>&1 9>&- &
  pid[$n]=$!
  local waited=0
  until ready "$n"; do
    [ "$stopping" = 1 ] && return 1
    if ! kill -0 "${pid[$n]}" 2>/dev/null; then
      wait "${pid[$n]}" && status[$n]=0 || status[$n]=$?
      log "$n exited (status ${status[$n]}) before it was ready; see $run_dir/$n.log"
      tail -n 5 "$run_dir/$n.log" >&2
      return 1
    fi
    waited=$((waited + 1))
    if [ "$waited" -gt "$(awk -v t="$ready_timeout" 'BEGIN { print int(t / 0.2) }')" ]; then
      log "$n not ready within $ready_timeout s"
      return 1
    fi
  done
  log "$n ready (pid ${pid[$n]})"
}

# Stops one process: SIGTERM, then SIGKILL after 5 s. Prints nothing if it was never started.
stop_pid() {
  local p=$1
  [ -n "$p" ] || return 0
  if kill -0 "$p" 2>/dev/null; then
    kill -TERM "$p" 2>/dev/null || true
    # A stopped process (SIGSTOP) acts on SIGTERM only once it runs: the daemon's way out
    # sends its STOP, which a SIGKILL would not.
    kill -CONT "$p" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$p" 2>/dev/null; then
      log "pid $p did not stop within 5 s: SIGKILL"
      kill -KILL "$p" 2>/dev/null || true
    fi
  fi
}

stop() {
  # Two statements: in one, ${pid[$n]} would expand with the caller's n.
  local n=$1
  local p=${pid[$n]:-}
  [ -n "$p" ] || return 0
  stop_pid "$p"
  if [ -z "${status[$n]:-}" ]; then
    wait "$p" && status[$n]=0 || status[$n]=$?
  fi
  pid[$n]=""
}

# Every way out of this script comes here (EXIT trap): the processes are stopped in reverse
# order, the daemon sending STOP on its way out, and the run is summarised. Further Ctrl-Cs are
# ignored, by this script and by what it runs from here on, so a second one cannot orphan them.
finished=0
finish() {
  local rc=$?
  [ "$finished" = 1 ] && return
  finished=1
  trap '' INT TERM HUP PIPE
  set +e
  for ((i = ${#names[@]} - 1; i >= 0; i--)); do stop "${names[i]}"; done
  stop_pid "$probe_pid"
  [ -n "$probe_pid" ] && wait "$probe_pid" 2>/dev/null
  "$tool" cleanup >>"$run_dir/supervisor.log" 2>&1 || log "cleanup of dead nodes failed"
  "$tool" leftovers >>"$run_dir/supervisor.log" 2>&1 || log "iceoryx2 resources remain (see $run_dir/supervisor.log)"
  local exits=()
  for n in "${names[@]}"; do exits+=("$n=${status[$n]:-255}:${restarts[$n]}"); done
  "$tool" summary --run-dir "$run_dir" --scenario "$scenario" --exit "${exits[@]}" || rc=1
  # The figures of the run, from its recording (a plotting failure is reported, not the run's).
  # The plotter holds the whole recording in memory, decompressed and parsed (several times the
  # file's size): a long run's (over 128 MB, about 10 minutes) is left to plot by hand, and the
  # step is bounded in time (Ctrl-C is ignored from here on).
  local mcap="$run_dir/run.mcap" plot_limit=$((128 * 1024 * 1024))
  if [ -s "$mcap" ] && [ "$(stat -c %s "$mcap")" -gt "$plot_limit" ]; then
    log "$mcap is over 128 MB: plot it by hand (plant-sim plot --from-mcap)"
  elif [ -s "$mcap" ]; then
    timeout 120 "$bin/plant-sim" plot --from-mcap "$mcap" --out-dir "$run_dir" >>"$run_dir/supervisor.log" 2>&1 \
      && log "plots rendered into $run_dir" || log "plotting $mcap failed (see $run_dir/supervisor.log)"
  fi
  for n in "${names[@]}"; do [ "${status[$n]:-255}" = 0 ] || rc=1; done
  rm -f "$lock"
  exit "$rc"
}
trap finish EXIT

# The machine's own stalls, measured beside the run (stalls.json): a deadline miss counts as
# explained only where the probe saw the machine stand still.
setsid "$bin/stall-probe" --out "$run_dir/stalls.json" --fifo-priority "$probe_priority" >>"$run_dir/stall-probe.log" 2>&1 9>&- &
probe_pid=$!
log "stall-probe running (pid $probe_pid)"

for n in "${names[@]}"; do
  if ! start "$n"; then
    [ "$(policy "$n")" = optional ] && [ "$stopping" = 0 ] || exit 1
    # A recorder given up on exits 0 on its SIGTERM: its failed start must still show.
    stop "$n"
    [ "${status[$n]:-0}" = 0 ] && status[$n]=1
    log "$n is optional: the run goes on without it"
  fi
done
log "all processes ready${duration:+, running for $duration s}"

started=$(date +%s.%N)
while [ "$stopping" = 0 ]; do
  sleep 0.1 || true
  if [ -n "$duration" ] && awk -v s="$started" -v d="$duration" -v now="$(date +%s.%N)" 'BEGIN { exit !(now - s >= d) }'; then
    log "duration reached"
    break
  fi
  for n in "${names[@]}"; do
    p=${pid[$n]}
    [ -n "$p" ] && ! kill -0 "$p" 2>/dev/null || continue
    wait "$p" && code=0 || code=$?
    pid[$n]=""
    log "$n exited with status $code"
    if [ "$(policy "$n")" = optional ]; then
      status[$n]=$code
      log "$n is optional: the run goes on without it"
    elif [ "$(policy "$n")" = on-failure ] && [ "$code" != 0 ] && [ "${restarts[$n]}" -lt "$max_restarts" ]; then
      restarts[$n]=$((restarts[$n] + 1))
      "$tool" cleanup >>"$run_dir/supervisor.log"
      log "restarting $n (restart ${restarts[$n]} of $max_restarts)"
      start "$n" || { status[$n]=$code; stopping=1; }
    else
      status[$n]=$code
      log "$n is not restarted (policy $(policy "$n")); stopping the run"
      # Give the plant's watchdog time to bring the robot to rest before the run ends.
      sleep 1 || true
      stopping=1
    fi
  done
done
[ "$stopping" = 1 ] && log "stopping on a signal or a process exit"
exit 0
