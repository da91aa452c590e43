#!/usr/bin/env bash
# One time-limited step of a resumable `mbeann-jax experiment`, from and back to an archive of its
# run directory, for runs longer than one job may last (a preemptible instance, a batch job
# with a wall-clock limit):
#
#   bash benchmarks/gpu_experiment.sh NAME SECONDS OUT_DIR [experiment options...]
#
# Run from the repository root. It restores runs/NAME (and the XLA compilation cache) from
# gpu_runs/NAME.tar.gz, or its .partNN pieces, when an earlier step left one (replacing whatever
# runs/NAME is there, so the archive is the one state that counts), runs
# `mbeann-jax experiment --out runs/NAME --time-limit SECONDS ...` (which stops cleanly with a
# checkpoint before a generation that would end past SECONDS), then packs runs/NAME into
# OUT_DIR/NAME.tar.gz and the cache into OUT_DIR/NAME.xla.tar.gz, beside the log OUT_DIR/NAME.log.
# `bash benchmarks/gpu_collect.sh NAME OUT_DIR` installs them in gpu_runs/, and the next step
# resumes where this one stopped. The same options must be given every time.
#
# An archive larger than MBEANN_PIECE_MIB MiB (default 15; 0 never splits) is split into
# NAME.tar.gz.part00, .part01, ... (restored by concatenation), for storage or transfer that
# limits a file's size; a cache larger than that is dropped (it only saves compile time).
# MBEANN_SETUP names a file to source first (to install or activate the Python environment);
# by default the current environment runs the experiment.
#
# SECONDS is a soft limit: the next generation is judged to take as long as the last, and one
# that recompiles (the node capacity grew) takes 10-15 s longer. So the experiment also has a
# hard deadline, SECONDS + MBEANN_GRACE (default 15) s: past it, it is killed and the archive
# packed anyway, holding the latest checkpoint (at most --checkpoint-every generations back;
# resuming replays them); the script then exits 3, which a caller's own timeout (124, 137)
# cannot be mistaken for. Keep SECONDS + MBEANN_GRACE + about 15 s (restoring and packing)
# within the job's own time limit.
set -o pipefail
name=$1
limit=$2
out=$3
shift 3 || { echo "usage: gpu_experiment.sh NAME SECONDS OUT_DIR [options]" >&2; exit 2; }
grace=${MBEANN_GRACE:-15}
piece_mib=${MBEANN_PIECE_MIB:-15}
[[ $limit =~ ^[0-9]+$ && $grace =~ ^[0-9]+$ ]] || {
  echo "gpu_experiment.sh: SECONDS ($limit) and MBEANN_GRACE ($grace) must be whole seconds" >&2
  exit 2
}
[[ $piece_mib =~ ^[0-9]+$ ]] || { echo "gpu_experiment.sh: MBEANN_PIECE_MIB must be whole MiB" >&2; exit 2; }
mkdir -p "$out" || exit 2
out=$(cd "$out" && pwd)
setup_log=$(mktemp)
if [ -n "${MBEANN_SETUP:-}" ]; then
  . "$MBEANN_SETUP" > "$setup_log" 2>&1 || { cat "$setup_log"; exit 1; }
fi
export PYTHONUNBUFFERED=1 MBEANN_JAX_CACHE_DIR=/tmp/xla
mkdir -p runs /tmp/xla
. benchmarks/gpu_archive.sh || exit 1
restore() {  # restore NAME DIR REPLACED: from gpu_runs/NAME.tar.gz or its pieces, when there
  local pieces
  mapfile -t pieces < <(archive_pieces gpu_runs "$1")
  [ "${#pieces[@]}" -eq 0 ] && return 0
  rm -rf "$3" && cat "${pieces[@]}" | tar -xzf - -C "$2"
}
restore "$name" runs "runs/$name" || { echo "restore of gpu_runs/$name failed" >&2; exit 1; }
restore "$name.xla" /tmp /tmp/xla
log="$out/$name.log"
{ date -u; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null; cat "$setup_log"; } 2>&1 | tee "$log"
echo "mbeann-jax experiment --out runs/$name --time-limit $limit $*" | tee -a "$log"
SECONDS=0
timeout --kill-after=5 "$((limit + grace))" \
  python -m mbeann_jax.cli experiment --out "runs/$name" --time-limit "$limit" --no-report "$@" \
  2>&1 | tr '\r' '\n' | tee -a "$log"
rc=$?
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
  echo "hard deadline: the experiment was killed at $((limit + grace)) s; the archive holds its" \
    "latest checkpoint (resume replays the generations after it)" | tee -a "$log"
  rc=3
fi
echo "experiment step: ${SECONDS} s, exit $rc" | tee -a "$log"
tar -czf "$out/$name.tar.gz" -C runs "$name"
tar -czf "$out/$name.xla.tar.gz" -C /tmp xla
if [ "$piece_mib" -gt 0 ]; then
  limit_bytes=$((piece_mib * 1024 * 1024))
  if [ "$(stat -c %s "$out/$name.tar.gz")" -gt "$limit_bytes" ]; then
    split -b "$limit_bytes" -d -a 2 "$out/$name.tar.gz" "$out/$name.tar.gz.part" && rm "$out/$name.tar.gz"
  fi
  if [ "$(stat -c %s "$out/$name.xla.tar.gz")" -gt "$limit_bytes" ]; then
    echo "XLA cache archive over $piece_mib MiB: dropped" | tee -a "$log"; rm "$out/$name.xla.tar.gz"
  fi
fi
ls -la "$out" | tee -a "$log"
exit $rc
