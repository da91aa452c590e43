#!/usr/bin/env bash
# One device call of a resumable `mbeann-jax experiment` on the GPU machine (device tool).
#
#   bash benchmarks/gpu_experiment.sh NAME SECONDS [experiment options...]
#
# Run from the repository root on the GPU machine, with `.whl` (or, with MBEANN_WHEELS=.whl-lean,
# the lean set of benchmarks/lean_wheels.sh) and `gpu_runs` carried. It restores runs/NAME (and
# the XLA compilation cache) from gpu_runs/NAME.tar.gz when an earlier call left one (replacing
# whatever runs/NAME a warm machine still holds, so the archive is the one state that counts),
# runs `mbeann-jax experiment --out runs/NAME --time-limit SECONDS ...` (which stops cleanly
# with a checkpoint before a generation that would end past SECONDS), then packs
# runs/NAME into $OUT/NAME.tar.gz and the cache into $OUT/NAME.xla.tar.gz, beside $OUT/NAME.log.
# `bash benchmarks/gpu_collect.sh NAME FILES_AT` here copies them into gpu_runs/ (committed: see
# gpu_runs/README.md) and the next call resumes where this one stopped.
# The device returns files of at most 16 MiB, so an archive over 15 MiB comes back split into
# NAME.tar.gz.part00, .part01, ... (restored by concatenation); a cache over 15 MiB is dropped
# (it only saves compile time). At most 8 files come back in all.
# SECONDS is a soft limit: the next generation is judged to take as long as the last, and one
# that recompiles (the node capacity grew) takes 10-15 s longer. So the experiment also has a
# hard deadline, SECONDS + MBEANN_GRACE (default 15) s: past it, it is killed and the archive
# packed anyway, holding the latest checkpoint (at most --checkpoint-every generations back;
# resuming replays them); the script then exits 3. Without it a device timeout would lose the
# whole call's work.
# Keep SECONDS + MBEANN_GRACE + about 15 s (setup and packing) within the device call's timeout.
set -o pipefail
name=$1
limit=$2
shift 2 || { echo "usage: gpu_experiment.sh NAME SECONDS [options]" >&2; exit 2; }
grace=${MBEANN_GRACE:-15}
[[ $limit =~ ^[0-9]+$ && $grace =~ ^[0-9]+$ ]] || {
  echo "gpu_experiment.sh: SECONDS ($limit) and MBEANN_GRACE ($grace) must be whole seconds" >&2
  exit 2
}
# MBEANN_SETUP replaces the wheel installation (tests use it to run the script off the device).
. "${MBEANN_SETUP:-benchmarks/gpu_setup.sh}" > /tmp/gpu_setup.log 2>&1 || { cat /tmp/gpu_setup.log; exit 1; }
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
log="$OUT/$name.log"
{ date -u; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader; grep -v '^WARNING\|^Failed to import' /tmp/gpu_setup.log; } 2>&1 | tee "$log"
echo "mbeann-jax experiment --out runs/$name --time-limit $limit $*" | tee -a "$log"
SECONDS=0
timeout --kill-after=5 "$((limit + grace))" \
  python -m mbeann_jax.cli experiment --out "runs/$name" --time-limit "$limit" --no-report "$@" \
  2>&1 | tr '\r' '\n' | tee -a "$log"
rc=$?
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
  echo "hard deadline: the experiment was killed at $((limit + grace)) s; the archive holds its" \
    "latest checkpoint (resume replays the generations after it)" | tee -a "$log"
  rc=3  # not 124/137, which the device tool reads as its own timeout
fi
echo "experiment call: ${SECONDS} s, exit $rc" | tee -a "$log"
limit_bytes=$((15 * 1024 * 1024))
tar -czf "$OUT/$name.tar.gz" -C runs "$name"
if [ "$(stat -c %s "$OUT/$name.tar.gz")" -gt "$limit_bytes" ]; then
  split -b "$limit_bytes" -d -a 2 "$OUT/$name.tar.gz" "$OUT/$name.tar.gz.part" && rm "$OUT/$name.tar.gz"
fi
tar -czf "$OUT/$name.xla.tar.gz" -C /tmp xla
if [ "$(stat -c %s "$OUT/$name.xla.tar.gz")" -gt "$limit_bytes" ]; then
  echo "XLA cache archive over 15 MiB: not returned" | tee -a "$log"; rm "$OUT/$name.xla.tar.gz"
fi
ls -la "$OUT" | tee -a "$log"
exit $rc
