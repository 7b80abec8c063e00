# Shortens a training log for the trip back from the GPU machine without hiding evidence:
# drops warp's per-module load lines, and keeps each distinct warning / contact-buffer
# overflow / "limit reached" line at most 3 times (then one count per distinct line at the end).
/^Module .* load on device/ { next }
tolower($0) ~ /warn|overflow|limit reached/ {
  if (++seen[$0] > 3) { next }
}
{ print; fflush() }
END { for (l in seen) if (seen[l] > 3) printf("[log_filter] %d x: %s\n", seen[l], l) }
