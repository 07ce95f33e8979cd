#!/usr/bin/env bash
# Copy the runs of a sweep (scripts/sweep.sh) into a folder worth committing, and back.
#
#   scripts/collect_runs.sh [--unfinished] RUN_DIR DEST
#   scripts/collect_runs.sh --restore DEST RUN_DIR
#
# For each run RUN_DIR/logs/<name>.done marks finished, DEST/<name>/ receives the run's
# TensorBoard event files, its stdout (as train.log) and its final model.pt where it saved one
# (--save-model), not its checkpoints. With --unfinished, each run that has a checkpoint and is
# not finished is copied too, with its newest checkpoint only (DEST/<name>/checkpoints/), so that a
# run longer than a working stretch survives the machine. Runs already in DEST are replaced (a run
# that finished loses the checkpoint kept while it was unfinished), unless DEST's copy is further on (its
# last logged update at a later step): that one is kept, and said so. Prints each run it copied.
# --restore puts DEST's runs back under RUN_DIR (where RUN_DIR does not hold them already): event
# files, checkpoints and model.pt in RUN_DIR/<name>/, train.log as RUN_DIR/logs/<name>.log, and an
# empty RUN_DIR/logs/<name>.done for a run without a checkpoint (finished); the sweep started again
# then skips the finished runs and resumes the others from their checkpoints.
set -euo pipefail

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }  # the comment above
die() { echo "collect_runs.sh: error: $*" >&2; exit 2; }
mode=finished
case "${1:-}" in
  -h|--help) usage; exit 0 ;;
  --unfinished) mode=unfinished; shift ;;
  --restore) mode=restore; shift ;;
  -*) die "unknown option '$1' (see --help)" ;;
esac
[ $# -eq 2 ] || die "give two folders, got $# (see --help)"
shopt -s nullglob

if [ "$mode" = restore ]; then
  dest=$1; run_dir=$2
  [ -d "$dest" ] || die "no folder '$dest' to restore from"
  mkdir -p "$run_dir/logs"
  for saved in "$dest"/*/; do
    name=$(basename "$saved")
    [ -e "$run_dir/$name" ] && { echo "kept    $name (already in $run_dir)"; continue; }
    events=("$saved"events.out.tfevents.*)
    [ ${#events[@]} -gt 0 ] || continue  # not a run folder
    staging=$(mktemp -d "$run_dir/.$name.XXXXXX")
    cp -pr "$saved". "$staging/"
    rm -f "$staging/train.log"
    [ -e "$saved/train.log" ] && cp -p "$saved/train.log" "$run_dir/logs/$name.log"
    checkpoints=("$saved"checkpoints/update_*.pt)
    [ ${#checkpoints[@]} -gt 0 ] || : > "$run_dir/logs/$name.done"
    mv "$staging" "$run_dir/$name"
    echo "restored $name ($([ ${#checkpoints[@]} -gt 0 ] && echo "resumes from $(basename "${checkpoints[-1]}")" || echo finished))"
  done
  exit 0
fi

run_dir=$1; dest=$2
[ -d "$run_dir/logs" ] || die "no sweep logs under '$run_dir' (expected $run_dir/logs)"
root=$(cd "$(dirname "$0")/.." && pwd)
python=${PYTHON:-python3}; [ -n "${PYTHON:-}" ] || [ ! -x "$root/.venv/bin/python" ] || python=$root/.venv/bin/python
last_step() { "$python" "$root/scripts/tensorboard_logs.py" "$1" || exit 2; }  # of a run's last logged update
mkdir -p "$dest"
copied=0
for folder in "$run_dir"/*/; do
  name=$(basename "$folder")
  [ "$name" = logs ] && continue
  checkpoints=("$folder"checkpoints/update_*.pt)  # zero-padded: the last by name is the newest
  if [ -e "$run_dir/logs/$name.done" ]; then checkpoints=()
  elif [ "$mode" = finished ] || [ ${#checkpoints[@]} -eq 0 ]; then continue
  fi
  events=("$folder"events.out.tfevents.*)
  [ ${#events[@]} -gt 0 ] || die "$name has no event files"
  if [ -d "$dest/$name" ]; then  # never an older state over a newer one
    ours=$(last_step "$folder"); theirs=$(last_step "$dest/$name")
    if [ "$theirs" -gt "$ours" ]; then
      echo "kept    $name in $dest: its copy there is further on (step $theirs) than $run_dir's (step $ours)"
      continue
    fi
  fi
  staging=$(mktemp -d "$dest/.$name.XXXXXX")  # filled first, then moved into place
  cp -p "${events[@]}" "$staging/"
  [ -e "$run_dir/logs/$name.log" ] && cp -p "$run_dir/logs/$name.log" "$staging/train.log"
  [ -e "$folder/model.pt" ] && [ ${#checkpoints[@]} -eq 0 ] && cp -p "$folder/model.pt" "$staging/model.pt"
  if [ ${#checkpoints[@]} -gt 0 ]; then mkdir "$staging/checkpoints"; cp -p "${checkpoints[-1]}" "$staging/checkpoints/"; fi
  rm -rf "$dest/$name"
  mv "$staging" "$dest/$name"
  chmod 755 "$dest/$name"
  echo "$name$([ ${#checkpoints[@]} -gt 0 ] && echo " (unfinished: $(basename "${checkpoints[-1]}"))")"
  copied=$((copied + 1))
done
echo "collected $copied runs into $dest" >&2
