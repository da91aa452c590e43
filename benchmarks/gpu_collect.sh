#!/usr/bin/env bash
# Installs the run archive that one step of benchmarks/gpu_experiment.sh packed into gpu_runs/,
# where the next step restores the run from:
#
#   bash benchmarks/gpu_collect.sh NAME DIR
#
# DIR is that step's OUT_DIR (or a copy of it). The run archive is whole (NAME.tar.gz) or in
# pieces (NAME.tar.gz.partNN). It is checked first (a step that packed nothing, or a truncated
# archive, fails here and leaves gpu_runs/ as it was); then whichever form DIR holds replaces
# both forms in gpu_runs/, because gpu_experiment.sh restores a whole archive in preference to
# pieces and a stale one would roll the run back. The XLA cache (NAME.xla.tar.gz) replaces the
# old one when DIR has one. The step's log stays in DIR.
set -euo pipefail
name=${1:?usage: gpu_collect.sh NAME DIR}
src=${2:?usage: gpu_collect.sh NAME DIR}
dst=gpu_runs
. "$(dirname "$0")/gpu_archive.sh" || exit 1
[ -d "$src" ] || { echo "gpu_collect.sh: no folder $src" >&2; exit 1; }
mapfile -t pieces < <(archive_pieces "$src" "$name")
if [ "${#pieces[@]}" -eq 0 ]; then
  echo "gpu_collect.sh: $src holds no archive of $name (the step packed nothing: see its log)" >&2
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
chmod -R u+w "$dst"
ls -la "$dst"
