#!/usr/bin/env bash
# Installs the carried wheels into /tmp/site on the GPU machine (device tool), which has jax with
# CUDA but no MuJoCo, gymnasium or brax, and puts them and the checkout on PYTHONPATH. Source it:
#   . benchmarks/gpu_setup.sh
# The wheels come from $MBEANN_WHEELS (default ./.whl, made by ../shared/device/fetch-gpu-wheels.sh
# plus the pure-Python dependencies of brax/flax/orbax in ./.whl/extra). A lean set
# (benchmarks/lean_wheels.sh -> ./.whl-lean, about 19 MB instead of 47 MB) leaves out what the
# device image already has (orbax-checkpoint, tensorstore, flax, optax, ...), so that a larger
# run archive fits beside it in the 64 MiB a device call may carry:
#   MBEANN_WHEELS=.whl-lean bash benchmarks/gpu_experiment.sh ...
wheels=${MBEANN_WHEELS:-.whl}
if ! compgen -G "$wheels/*.whl" >/dev/null; then
  echo "gpu_setup.sh: no wheels in $wheels/ (carry it with the device call)" >&2
  return 1 2>/dev/null || exit 1
fi
extra=()
if compgen -G "$wheels/extra/*.whl" >/dev/null; then extra=("$wheels"/extra/*.whl); fi
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target /tmp/site "$wheels"/*.whl "${extra[@]}" || return 1 2>/dev/null || exit 1
export PYTHONPATH=/tmp/site:$PWD
export JAX_DEFAULT_MATMUL_PRECISION=highest
export MUJOCO_GL=disable  # nothing here renders; egl needs carried GL libraries (device README)
# Which copy of each package runs (carried in /tmp/site, or the image's): a lean set relies on
# the image's versions, so they go into the log.
python3 - <<'PY' || { echo "gpu_setup.sh: an import failed (see above)" >&2; return 1 2>/dev/null || exit 1; }
import importlib.metadata as md
for name in ("jax", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint",
             "tensorstore", "gymnasium"):
    try:
        where = "carried" if "/tmp/site" in str(md.distribution(name).locate_file("")) else "image"
        print(f"{name} {md.version(name)} ({where})", end="; ")
    except md.PackageNotFoundError:
        print(f"{name} missing", end="; ")
print()
import brax.envs.base, mujoco, mujoco.mjx, orbax.checkpoint, optax  # noqa: E401,F401
PY
