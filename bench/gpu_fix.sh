#!/usr/bin/env bash
# After .gpu/p4: swap in mujoco 4.0.1 (matching mujoco-core) and add tyro's and gymnasium's own dependencies.
# Make .gpu/fix here first (../shared/gpu/stage packs mujoco 4.1.0 with mujoco-core 4.0.1 and no dependencies):
#   python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#     --platform manylinux_2_28_x86_64 -d .gpu/fix mujoco==4.0.1 docstring-parser typeguard typing-extensions \
#     cloudpickle farama-notifications shtab
# then send it with carry [".gpu/p4", ".gpu/fix"].
set -e
test -d /tmp/site/warp || exit 3
if [ ! -f /tmp/site/.asp_fixed ]; then
  rm -rf /tmp/site && rm -f /tmp/gpuwheels/mujoco-4.1.0-py3-none-any.whl && cp .gpu/fix/*.whl /tmp/gpuwheels/
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /tmp/gpuwheels/*.whl
  touch /tmp/site/.asp_fixed
fi
