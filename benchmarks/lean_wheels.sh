#!/usr/bin/env bash
# Makes ./.whl-lean: the subset of ./.whl that the device image lacks (the MuJoCo family, brax and
# its small dependencies, gymnasium), about 19 MB instead of 47 MB. The image already holds
# orbax-checkpoint, tensorstore, flax, optax and their dependencies (device KINDS.md, "Python
# packages already there"), so those are left out and the image's versions run; gpu_setup.sh
# logs which versions those are. pyopengl (3.2 MB) is left out too: with MUJOCO_GL=disable
# (gpu_setup.sh) nothing imports it, nor brax's flask or tensorboardX (checked on a CPU by making
# those imports fail). Use it with:  MBEANN_WHEELS=.whl-lean bash benchmarks/gpu_experiment.sh ...
set -euo pipefail
src=.whl
dst=.whl-lean
keep=(mujoco- mujoco_core- mujoco_mjx- trimesh- glfw- brax- gymnasium- farama_notifications-
      extra/jaxopt- extra/ml_collections- extra/nest_asyncio2-)
compgen -G "$src/*.whl" >/dev/null || { echo "no wheels in $src/: run ../shared/device/fetch-gpu-wheels.sh" >&2; exit 1; }
rm -rf "$dst"
mkdir -p "$dst"
for prefix in "${keep[@]}"; do
  found=("$src/$prefix"*.whl)
  [ -e "${found[0]}" ] || { echo "missing $src/$prefix*.whl" >&2; exit 1; }
  cp "${found[@]}" "$dst/"
done
ls -la "$dst"
du -sh "$dst"
