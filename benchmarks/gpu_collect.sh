#!/usr/bin/env bash
# Copies what one device call of benchmarks/gpu_experiment.sh returned into gpu_runs/, here:
#
#   bash benchmarks/gpu_collect.sh NAME FILES_AT
#
# FILES_AT is the folder the device tool put the call's $OUT files in. The run archive comes back
# whole (NAME.tar.gz) or in pieces (NAME.tar.gz.partNN). It is checked first (a call that packed
# nothing, or a truncated archive, fails here and leaves gpu_runs/ as it was); then whichever form
# came replaces both forms in gpu_runs/, because gpu_experiment.sh restores a whole archive in
# preference to pieces and a stale one would roll the run back. The XLA cache (NAME.xla.tar.gz)
# replaces the old one when it came back, and the call's log is appended to gpu_runs/NAME.calls.log.
#
# gpu_runs/ is committed (all but the XLA caches): a run that spans sessions survives a fresh
# checkout only through git (gpu_runs/README.md). Commit the archive at the end of each session.
set -euo pipefail
name=${1:?usage: gpu_collect.sh NAME FILES_AT}
src=${2:?usage: gpu_collect.sh NAME FILES_AT}
dst=gpu_runs
. "$(dirname "$0")/gpu_archive.sh" || exit 1
[ -d "$src" ] || { echo "gpu_collect.sh: no folder $src" >&2; exit 1; }
mapfile -t pieces < <(archive_pieces "$src" "$name")
if [ "${#pieces[@]}" -eq 0 ]; then
  echo "gpu_collect.sh: $src holds no archive of $name (the call packed nothing: see its log)" >&2
  exit 1
fi
if ! cat "${pieces[@]}" | tar -tzf - >/dev/null; then
  echo "gpu_collect.sh: the archive in $src is unreadable; gpu_runs/ left as it was" >&2
  exit 1
fi
mkdir -p "$dst"
rm -f "$dst/$name.tar.gz" "$dst/$name.tar.gz.part"*
cp "${pieces[@]}" "$dst/"
if [ -f "$src/$name.xla.tar.gz" ]; then cp "$src/$name.xla.tar.gz" "$dst/"; fi
if [ -f "$src/$name.log" ]; then
  grep -v '^$' "$src/$name.log" >> "$dst/$name.calls.log" || true
fi
chmod -R u+w "$dst"
ls -la "$dst"
