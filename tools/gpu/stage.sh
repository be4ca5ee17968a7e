#!/usr/bin/env bash
# Build what a GPU call carries (see README.md here), from the repository root, on this machine:
#   bash tools/gpu/stage.sh            # .whl (wheels, from PyPI), .gpu (RSS weights, pybullet_data), .stable (HEAD)
#   bash tools/gpu/stage.sh --stable   # only .stable: a snapshot of HEAD, so edits here do not change a run
# Then, with the device tool's `run` (carry [".whl", ".gpu", ".stable"]):
#   cd .stable && ln -sfn ../.whl .whl && ln -sfn ../.gpu .gpu && ln -sfn ../data data && bash tools/gpu/gpu_suite.sh PART
# Existing .whl and .gpu are kept (delete them to rebuild); .stable is always rebuilt.
set -euo pipefail
cd "$(dirname "$0")/../.."
SHARED=${GG_SHARED:-../shared}
if [[ "${1:-}" != "--stable" ]]; then
  if [[ ! -d .whl ]]; then
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
      --platform manylinux2014_x86_64 -d .whl.tmp mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0 \
      trimesh==5.2.4 glfw websockets imageio tifffile
    mv .whl.tmp .whl
  fi
  if [[ ! -f .gpu/pybullet_data.tar.xz ]]; then
    [[ -f "$SHARED/weights/ggcnn_rss_epoch29.hdf5" ]] || { echo "stage: $SHARED/weights/ggcnn_rss_epoch29.hdf5 is missing" >&2; exit 1; }
    src=$(python3 -c "import pybullet_data; print(pybullet_data.getDataPath())")
    tmp=$(mktemp -d)
    python3 -c "import shutil, sys; shutil.copytree(sys.argv[1], sys.argv[2], ignore=lambda d, names: [n for n in names if '.' in n and not n.endswith(('.obj', '.urdf'))])" "$src/random_urdfs" "$tmp/pybullet_data/random_urdfs"
    printf 'import os\n\n\ndef getDataPath():\n    return os.path.dirname(__file__)\n' > "$tmp/pybullet_data/__init__.py"
    mkdir -p .gpu
    cp "$SHARED/weights/ggcnn_rss_epoch29.hdf5" .gpu/
    tar -cJf .gpu/pybullet_data.tar.xz.tmp -C "$tmp" pybullet_data && mv .gpu/pybullet_data.tar.xz.tmp .gpu/pybullet_data.tar.xz
    rm -rf "$tmp"
  fi
fi
rm -rf .stable && mkdir .stable
git archive HEAD gg experiments tools benchmarks pyproject.toml | tar -x -C .stable
du -sh .whl .gpu .stable data 2>/dev/null
# The device tool refuses a call whose tracked files plus carried folders exceed 64 MiB.
total=$(( $(git ls-files -z | xargs -0 stat -c %s 2>/dev/null | awk '{s += $1} END {print s + 0}') + $(du -sb .whl .gpu .stable 2>/dev/null | awk '{s += $1} END {print s + 0}') ))
echo "travels: $(( total / 1048576 )) MiB of the device call's 64 MiB (tracked files + .whl .gpu .stable)"
if (( total >= 64 * 1048576 )); then
  echo "stage: over 64 MiB: move large tracked results out of the working tree for the call (and back after it);" \
       "the largest (results/search_gpu is needed by part search):" >&2
  git ls-files -z results | xargs -0 du -b 2>/dev/null | sort -rn | grep -v "results/search_gpu/" | head -12 >&2
fi
