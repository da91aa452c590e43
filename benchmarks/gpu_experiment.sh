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
set -o pipefail
name=$1
limit=$2
shift 2 || { echo "usage: gpu_experiment.sh NAME SECONDS [options]" >&2; exit 2; }
. benchmarks/gpu_setup.sh > /tmp/gpu_setup.log 2>&1 || { cat /tmp/gpu_setup.log; exit 1; }
export PYTHONUNBUFFERED=1 MBEANN_JAX_CACHE_DIR=/tmp/xla
mkdir -p runs /tmp/xla
restore() {  # restore ARCHIVE DIR REPLACED: from ARCHIVE or its .partNN pieces, when there
  if [ -f "$1" ]; then rm -rf "$3" && tar -xzf "$1" -C "$2"
  elif compgen -G "$1.part*" >/dev/null; then rm -rf "$3" && cat "$1".part* | tar -xzf - -C "$2"; fi
}
restore "gpu_runs/$name.tar.gz" runs "runs/$name" || { echo "restore of gpu_runs/$name failed" >&2; exit 1; }
restore "gpu_runs/$name.xla.tar.gz" /tmp /tmp/xla
log="$OUT/$name.log"
{ date -u; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader; grep -v '^WARNING\|^Failed to import' /tmp/gpu_setup.log; } 2>&1 | tee "$log"
echo "mbeann-jax experiment --out runs/$name --time-limit $limit $*" | tee -a "$log"
SECONDS=0
python -m mbeann_jax.cli experiment --out "runs/$name" --time-limit "$limit" --no-report "$@" \
  2>&1 | tr '\r' '\n' | tee -a "$log"
rc=$?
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
