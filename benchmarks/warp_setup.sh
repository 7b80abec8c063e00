# Source on the GPU machine after gpu_setup.sh: installs the carried MuJoCo Warp payload.
# warp-lang + mujoco-warp (>= 142 MB as wheels) are over one call's 64 MiB carry, so they
# travel as one xz tarball of the installed packages split in two (`warp_payload.sh` here):
# `.wp1/` on one call, `.wp2/` (+ payload.sha256, + any extra *.whl that did not fit the
# first call) on the next, same warm machine. Each call copies its part to /tmp/wp; the call
# that finds both verifies, unpacks into /tmp/site and sets WARP_READY=1 (`bad`: checksum mismatch). A warp kernel cache
# from an earlier run on the same chip (`.wpcache/warp_kcache.tar.xz.*`) skips the cold
# NVRTC compile.
mkdir -p /tmp/wp
cp .wp1/* .wp2/* .wpcache/* /tmp/wp/ 2>/dev/null
WARP_READY=0
if [ ! -d /root/.cache/warp ] && ls /tmp/wp/warp_kcache.tar.xz.* >/dev/null 2>&1; then
  mkdir -p /root/.cache && cat /tmp/wp/warp_kcache.tar.xz.* | xz -dc | tar -xf - -C /root/.cache \
    && echo "warp kernel cache: unpacked $(ls /root/.cache/warp/* | wc -l) modules"
fi
if ls /tmp/wp/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site /tmp/wp/*.whl && rm -f /tmp/wp/*.whl
fi
if [ -f /tmp/site/.warp_ok ]; then
  WARP_READY=1
elif [ -f /tmp/wp/wp_part_00 ] && [ -f /tmp/wp/wp_part_01 ]; then
  cat /tmp/wp/wp_part_00 /tmp/wp/wp_part_01 > /tmp/wp/payload.tar.xz
  if (cd /tmp/wp && echo "$(cut -d' ' -f1 payload.sha256)  payload.tar.xz" | sha256sum -c --quiet); then
    tar -xJf /tmp/wp/payload.tar.xz -C /tmp/site && touch /tmp/site/.warp_ok && WARP_READY=1
    rm -f /tmp/wp/payload.tar.xz /tmp/wp/wp_part_0*
  else
    echo "warp payload: checksum mismatch"; WARP_READY=bad
  fi
else
  echo "warp payload: have $(ls /tmp/wp | tr '\n' ' '); carry the other part next"
fi
# Bring the kernel cache back (for `.wpcache/` next time): WARP_CACHE_OUT=1 after a run.
warp_cache_out() {
  [ -d /root/.cache/warp ] && tar -cf - -C /root/.cache warp | xz -T0 -6 \
    | split -b 15000000 -d - $OUT/warp_kcache.tar.xz. && ls -la $OUT/warp_kcache.tar.xz.*
}
