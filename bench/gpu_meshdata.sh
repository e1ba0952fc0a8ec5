#!/usr/bin/env bash
# The GPU machine has no pybullet, so no pybullet_data, whose meshes asp.scene.meshes loads (session 23's mesh benches
# stopped at "mesh objects from pybullet_data need the package pybullet"). bench/gpu_meshdata.sh builds
# .gpu/pbd/pybullet_data: the package's __init__.py, every random object's .obj and the named meshes asp/meshes.py
# loads (1,006 meshes, 21 MiB). Run it after ../shared/gpu/stage (which removes .gpu), carry .gpu/pbd into a call and put
# $PWD/.gpu/pbd on PYTHONPATH there.
set -euo pipefail
ROOT=$PWD
SRC=$(.venv/bin/python -c "import pybullet_data; print(pybullet_data.getDataPath())")
DST=$ROOT/.gpu/pbd/pybullet_data
rm -rf "$ROOT/.gpu/pbd"
mkdir -p "$DST"
cp "$SRC/__init__.py" "$DST/"
NAMED=$(.venv/bin/python -c "from asp.meshes import NAMED; print('\n'.join(v[0] for v in NAMED.values()))")
(cd "$SRC" && { find random_urdfs -name "*.obj"; echo "$NAMED"; } | sort -u | xargs cp --parents -t "$DST")
echo "$(find "$DST" -name "*.obj" | wc -l) meshes, $(du -sh "$ROOT/.gpu/pbd" | cut -f1), in .gpu/pbd"
