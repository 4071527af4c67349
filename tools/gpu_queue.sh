#!/usr/bin/env bash
# A queue of GPU jobs that outlives device calls: one detached runner works through a job file
# while each device call waits on it, then returns the jobs finished so far.
#   WAIT_S=540 bash tools/gpu_queue.sh OUT JOBS_FILE      # and the same again, at once, until
#                                                          # it prints "queue: done"
# JOBS_FILE: one job a line, `NAME TIMEOUT_S COMMAND...` (# starts a comment). COMMAND runs in
# bash in the repository root with $JOB = the job's directory (/tmp/gpuq/NAME: write outputs
# there) and PYTHONPATH=/tmp/warpsite:/tmp/site:$PWD (stage mujoco and Warp first:
# tools/gpu_warp_bench.sh --stage / --unpack). Jobs run one after another; a job that has an
# exit status is not run again, so a call after the runner died continues with the next job.
# Each finished job comes back as OUT/NAME.tgz (its directory, its log, its exit status and
# wall time); OUT/queue.txt says where every job stands. The device returns at most 8 files of
# at most 16 MiB a call: an archive over 15 MB comes in parts, and one that does not fit this
# call's 8 files waits for the next call.
set -u
OUT=${1:?out}; JOBS=${2:?jobs file}; WAIT_S=${WAIT_S:-540}
Q=/tmp/gpuq; mkdir -p "$Q/done" "$OUT"; touch "$Q/sent"
[ -f "$JOBS" ] || { echo "no jobs file $JOBS"; exit 2; }
export PYTHONPATH=/tmp/warpsite:/tmp/site:$PWD PYTHONUNBUFFERED=1
if [ "${QUEUE_RUNNER:-}" = 1 ]; then  # the detached runner itself
  grep -v '^\s*\(#\|$\)' "$JOBS" | while read -r name limit cmd; do
    J=$Q/$name; [ -f "$J/rc" ] && continue
    mkdir -p "$J"; t0=$(date +%s); echo "$(date +%T) start" > "$J/time.txt"
    JOB=$J timeout -k 10 "$limit" bash -c "$cmd" > "$J/log" 2>&1 < /dev/null; rc=$?
    echo "$(date +%T) end, exit $rc, $(( $(date +%s) - t0 )) s" >> "$J/time.txt"; echo $rc > "$J/rc"
    tar -C "$Q" --exclude=.jax_cache -czf "$Q/done/$name.tgz" "$name"
  done
  exit 0
fi
if [ -f "$Q/pid" ] && kill -0 "$(cat "$Q/pid")" 2>/dev/null; then
  echo "queue: the runner is going on (pid $(cat "$Q/pid"))"
else
  QUEUE_RUNNER=1 setsid bash "$0" "$OUT" "$JOBS" < /dev/null > "$Q/runner.log" 2>&1 &
  echo $! > "$Q/pid"; echo "queue: started the runner (pid $!)"
fi
T0=$(date +%s)
while kill -0 "$(cat "$Q/pid")" 2>/dev/null && (( $(date +%s) - T0 < WAIT_S )); do sleep 5; done
running=$(kill -0 "$(cat "$Q/pid")" 2>/dev/null && echo 1 || echo 0)
{
  echo "after this call's $(( $(date +%s) - T0 )) s of waiting, on $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
  grep -v '^\s*\(#\|$\)' "$JOBS" | while read -r name limit cmd; do
    J=$Q/$name
    if [ -f "$J/rc" ]; then echo "$name: exit $(cat "$J/rc") ($(tail -n 1 "$J/time.txt"))"
    elif [ -d "$J" ]; then echo "$name: running since $(head -n 1 "$J/time.txt")"
    else echo "$name: waiting"; fi
  done
} | tee "$OUT/queue.txt"
. "$(dirname "$0")/device_send.sh"  # send FILE NAME: into OUT, in 15-MB parts if larger
for f in "$Q"/done/*.tgz; do
  [ -f "$f" ] || continue; n=$(basename "$f")
  grep -qx "$n" "$Q/sent" && continue
  send "$f" "$n" && echo "$n" >> "$Q/sent"
done
for J in "$Q"/*/; do  # the tail of what runs now
  [ -f "$J/log" ] && [ ! -f "$J/rc" ] && { echo "--- $(basename "$J") (running):"; tr '\r' '\n' < "$J/log" | grep -v -i "warp\|^Module\|overflow\|iterations limit" | tail -n 8; }
done
(( running )) && { echo "queue: running"; exit 4; }
echo "queue: done"; exit 0
