#!/usr/bin/env bash
# After .gpu/p4: swap in mujoco 4.0.1 (matching mujoco-core) and add tyro's and gymnasium's own dependencies.
set -e
test -d /tmp/site/warp || exit 3
if [ ! -f /tmp/site/.asp_fixed ]; then
  rm -rf /tmp/site && rm -f /tmp/gpuwheels/mujoco-4.1.0-py3-none-any.whl && cp .gpu/fix/*.whl /tmp/gpuwheels/
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /tmp/gpuwheels/*.whl
  touch /tmp/site/.asp_fixed
fi
