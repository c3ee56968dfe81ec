# Sourced by the experiment scripts under docs/results/: `group <dir> <train.py overrides...>` trains
# one seed group into <dir>, resumably. Skipped when another process trains it or it is complete
# (seed_group.json without a running/preempted/stopped seed); resumed (train.py resume=<dir>) when
# its seeds have checkpoints. The run's output goes to $dir.log with GROUP_LOGS=1, else nowhere.
# Needs PY (the python to run).
group() {  # group <dir> <overrides...>
  local dir=$1; shift
  if pgrep -f "hydra.run.dir=$dir( |$)" > /dev/null; then echo "skip $dir (being trained by another process)"; return; fi
  if [ -f "$dir/seed_group.json" ] && ! grep -q '"running"\|"preempted"\|"stopped"' "$dir/seed_group.json"; then
    echo "skip $dir (complete)"; return
  fi
  local resume=()
  if ls "$dir"/s*/checkpoints/last.pt > /dev/null 2>&1; then resume=("resume=$dir"); fi
  local log=/dev/null
  if [ -n "${GROUP_LOGS:-}" ]; then log="$dir.log"; fi
  echo "$(date -u +%FT%TZ) start $dir ${resume[*]}"
  $PY train.py "$@" "${resume[@]}" hydra.run.dir="$dir" logger.progress_bar=false > "$log" 2>&1
  echo "$(date -u +%FT%TZ) end $dir rc=$?"
}
