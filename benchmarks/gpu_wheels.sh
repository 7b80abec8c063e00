# Here (not on the GPU machine): fetch the wheels the GPU machine lacks (it has Python 3.12,
# JAX 0.11.2 + CUDA, numpy, scipy, PyTorch; nothing can be fetched there) and build the
# carried folders, all git-ignored:
#   .whl/   our runtime's pure/compiled wheels minus tensorstore (one call, with .carry/)
#   .carry/ the menagerie Panda tarball (from ../shared); files named in CARRY_FILES
#           (e.g. teacher exports, a problem JSON) are copied in beside it
#   .wp1/ .wp2/  warp-lang + mujoco-warp as a split tarball, tensorstore's wheel in .wp2/
# Calls on the device, back to back on one warm machine (it stays warm 30 s):
#   1. carry [.whl, .carry]: `source benchmarks/gpu_setup.sh`
#   2. carry [.wp1]: `source benchmarks/gpu_setup.sh; source benchmarks/warp_setup.sh`
#   3. carry [.wp2]: the job (skills_gpu.sh, ppo_pick_gpu.sh, warp_gpu.sh source both)
# Usage: bash benchmarks/gpu_wheels.sh   (pip download needs PyPI)
# EXTRA="brax==0.14.2 playground==... ml-collections==..." adds wheels (e.g. for the MuJoCo
# Playground baseline scripts); keep .whl + .carry under the 64 MiB carry limit.
set -e
cd "$(dirname "$0")/.."
PY=${PY:-python3}
for d in .whl .carry .wp1 .wp2; do grep -qx "/$d/" .git/info/exclude 2>/dev/null || echo "/$d/" >> .git/info/exclude; done
rm -rf .whl && mkdir -p .whl .carry
# Versions: pyproject's pins and what they resolve to (see `pip freeze` of a fresh install).
WHEELS="mujoco==3.17.0 mujoco-mjx==3.17.0 mujoco-menagerie==2026.10.4 flax==0.12.12 optax==0.2.8
  orbax-checkpoint==0.12.8 tensorstore==0.1.87 trimesh==5.2.0 manifold3d==3.5.5 rtree==1.4.1
  absl-py==2.5.1 aiofiles==25.1.0 cloudpickle==3.1.3 etils==1.15.0 flatbuffers==25.12.19
  glfw==2.11.1 humanize==4.17.0 imageio==2.38.2 markdown-it-py==4.3.0 mdurl==0.1.2
  msgpack==1.2.4 rich==15.0.0 simplejson==4.3.0 treescope==0.1.11 ompl==2.0.1"
$PY -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_24_x86_64 \
  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux1_x86_64 \
  --platform any -d .whl $WHEELS ${EXTRA:-}
mv .whl/tensorstore-*.whl /tmp/
[ -f ../shared/menagerie/franka_emika_panda.tar.xz ] && cp ../shared/menagerie/franka_emika_panda.tar.xz .carry/
for f in ${CARRY_FILES:-}; do cp -r "$f" .carry/; done
bash benchmarks/warp_payload.sh "" /tmp/tensorstore-*.whl >/dev/null
du -sb .whl .carry .wp1 .wp2
