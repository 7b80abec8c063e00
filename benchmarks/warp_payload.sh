# Here (not on the GPU machine): pack this venv's warp-lang + mujoco-warp (+ absl) for
# `warp_gpu.sh` as two git-ignored carry folders, .wp1/ and .wp2/ (each under 64 MiB).
# Usage: bash benchmarks/warp_payload.sh [SITE_PACKAGES] [EXTRA_WHEEL...]
# EXTRA_WHEELs (wheels that did not fit the `.whl/` call) go into .wp2/ and the split moves
# so that both parts stay the same size (`warp_setup.sh` installs them).
set -e
SITE=${1:-$(python3 -c "import warp, os; print(os.path.dirname(os.path.dirname(warp.__file__)))")}
shift || true
EXTRA=(); for w in "$@"; do EXTRA+=("$(realpath "$w")"); done
cd "$(dirname "$0")/.."
ROOT=$PWD
grep -qx '/.wp1/' .git/info/exclude 2>/dev/null || printf '/.wp1/\n/.wp2/\n' >> .git/info/exclude
rm -rf .wp1 .wp2 && mkdir -p .wp1 .wp2
(cd "$SITE" && tar --exclude='__pycache__' --exclude='warp/tests' --exclude='warp/examples' \
  --exclude='mujoco_warp/test_data' --exclude='*_test.py' \
  -cf - warp warp_lang-*.dist-info mujoco_warp mujoco_warp-*.dist-info absl absl_py-*.dist-info) \
  | xz -T0 -6 > /tmp/wp_payload.tar.xz
extra=0; for w in "${EXTRA[@]}"; do extra=$(( extra + $(stat -c %s "$w") )); done
half=$(( ($(stat -c %s /tmp/wp_payload.tar.xz) + extra + 1) / 2 ))
split -b "$half" -d /tmp/wp_payload.tar.xz /tmp/wp_part_
mv /tmp/wp_part_00 .wp1/ && mv /tmp/wp_part_01 .wp2/
(cd /tmp && sha256sum wp_payload.tar.xz) > .wp2/payload.sha256
for w in "${EXTRA[@]}"; do cp "$w" .wp2/; done
ls -la "$ROOT"/.wp1 "$ROOT"/.wp2
