# Source: carry PPO runs across device sessions (a run longer than one session's GPU time).
# ckpt_carry_out ROOT DEST NAME...: each run's config.json, metrics.jsonl, eval.json, newest
#   checkpoint, best evaluation (policy + score: `keep_best`, early stop) and kept pre-grasps
#   (`grasp_keep.json`) as DEST/NAME.tar
#   (the device's $OUT/ckpt; keep them in `.ckpt/` here, git-ignored).
# ckpt_carry_in ROOT [SRC]: unpacks SRC/*.tar (default `.ckpt`) into ROOT for the runs that
#   ROOT does not hold yet, so `genjax train ... --resume` continues them.
ckpt_carry_out() {
  local root=$1 dest=$2 name last; shift 2
  mkdir -p "$dest"
  for name in "$@"; do
    last=$(ls "$root/$name/checkpoints" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1)
    [ -n "$last" ] || continue
    (cd "$root" && tar -cf "$dest/$name.tar.part" "$name/config.json" "$name/metrics.jsonl" \
      $(ls -d "$name/eval.json" "$name/grasp_keep.json" "$name/checkpoints/best" \
        "$name/checkpoints/best_eval.json" 2>/dev/null) "$name/checkpoints/$last") \
      && mv "$dest/$name.tar.part" "$dest/$name.tar" && echo "carried out: $name (checkpoint $last)"
  done
}
ckpt_carry_in() {
  local root=$1 src=${2:-.ckpt} t
  mkdir -p "$root"
  for t in "$src"/*.tar; do
    [ -f "$t" ] && [ ! -d "$root/$(basename "$t" .tar)" ] && tar -xf "$t" -C "$root" \
      && echo "carried in: $t"
  done
  return 0
}
