# Bring a DAgger student (`genjax distill` export: student.json + ~113 MB of safetensors
# weights) back from the GPU machine, whose $OUT returns at most 64 MB a call, in 16 MB pieces
# over consecutive calls on the same warm machine (the jax.export program is left there:
# `load_student` rebuilds the net from the weights when it is absent).
# On the device (repo root):  bash benchmarks/student_fetch.sh out NAME PART
#   NAME: a run of skills_gpu.sh ($SKILLS_ROOT/NAME/export, default /tmp/skills); PART 0, 1, ...:
#   four pieces (PIECE_BYTES, default 16000000) each (part 0 also carries student.json); prints
#   how many parts there are.
# Here:  bash benchmarks/student_fetch.sh join DEST DIR...
#   DIR: the calls' files_at folders, in any order; writes DEST/student.json and
#   DEST/student.safetensors (temp + rename) and checks the weights' sha256 against student.json.
set -e
if [ "$1" = out ]; then
  name=$2; part=${3:-0}; src=${SKILLS_ROOT:-/tmp/skills}/$name/export; pieces=$src/../fetch_pieces
  [ -f $src/student.json ] || { echo "no student export in $src"; exit 1; }
  rm -rf $pieces; mkdir -p $pieces  # split afresh each call (< 1 s)
  split -b ${PIECE_BYTES:-16000000} -d -a 2 $src/student.safetensors $pieces/$name.w.
  n=$(ls $pieces/$name.w.* | wc -l)
  echo "$name: $n pieces, $(( (n + 3) / 4 )) parts"
  [ "$part" = 0 ] && cp $src/student.json $OUT/$name.student.json
  ls $pieces/$name.w.* | sed -n "$(( part * 4 + 1 )),$(( part * 4 + 4 ))p" | xargs -r cp -t $OUT
  ls -la $OUT
elif [ "$1" = join ]; then
  dest=$2; shift 2
  mkdir -p "$dest"
  cfg=$(for d in "$@"; do ls "$d"/*.student.json 2>/dev/null || true; done | head -1)
  [ -n "$cfg" ] || { echo "no NAME.student.json among $*"; exit 1; }
  name=$(basename "$cfg" .student.json)
  # pieces sorted by their two-digit index, wherever they came back
  for d in "$@"; do ls "$d"/$name.w.* 2>/dev/null || true; done \
    | awk -F. '{print $NF "\t" $0}' | sort -n | cut -f2- | xargs cat > "$dest/student.safetensors.tmp"
  python3 - "$cfg" "$dest/student.safetensors.tmp" <<'PY' || { rm -f "$dest/student.safetensors.tmp"; exit 1; }
import hashlib, json, sys
rec = json.load(open(sys.argv[1]))
want = rec["sha256"]["student.safetensors"]
got = hashlib.sha256(open(sys.argv[2], "rb").read()).hexdigest()
sys.exit(0 if got == want else f"student.safetensors: sha256 {got[:12]} != {want[:12]} (a piece missing?)")
PY
  mv "$dest/student.safetensors.tmp" "$dest/student.safetensors"
  cp "$cfg" "$dest/student.json.tmp" && mv "$dest/student.json.tmp" "$dest/student.json"
  echo "joined $name into $dest"
else
  echo "usage: student_fetch.sh out NAME PART | join DEST DIR..."; exit 2
fi
