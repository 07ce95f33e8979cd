#!/usr/bin/env bash
# Run a grid of methods x environments x seeds, locally or as a Slurm job array.
#
#   scripts/sweep.sh PRESET [--jobs N] [--dry-run] [--no-check] [--seeds S] [--total-timesteps T] [--envs A,B]
#                    [--methods M,N] [--label L] [--code DIR] [--run-dir DIR] [--cpus C] [--max-runs N]
#                    [--slurm [--gpus G] [--time HH:MM:SS] [--partition P] [--max-running K]
#                             [--signal SECONDS] [--no-requeue]] [-- extra flags]
#
# Presets: paper-procgen, paper-dmc, paper-pybullet (the paper's grids) and smoke (a tiny grid, eager);
# --envs and --methods run comma-separated subsets with the preset's script and settings. --seeds
# takes N (seeds 1..N), A-B or a comma list, each seed in the script's range; a sweep of more than --max-runs
# runs (default 10,000) is refused. Runs go environment by environment, seed by seed:
# every method's seed before the next seed, so that a partial sweep stays balanced. Each run is
# named <env>__<method>__<seed> (<env>__<method>-<L>__<seed> with --label L, for a variant set by
# the extra flags) under --run-dir (default runs/PRESET), logs to <run-dir>/logs/<name>.log
# (appending when resumed) and is marked <run-dir>/logs/<name>.done (holding its --total-timesteps)
# when it finishes, so a stopped sweep started again skips finished runs and resumes the others from
# their checkpoints (--resume auto), and one started with a larger --total-timesteps continues the
# finished runs to it (where the script allows: without --anneal-lr); a run that another local sweep
# is running (it holds <name>.lock) is skipped.
# --code DIR runs the training scripts of another checkout (a frozen commit).
# Locally --jobs runs at a time (default: the cores), each with cores / jobs torch threads, or --cpus.
# --slurm writes <run-dir>/sweep.slurm, one array task per run with --cpus CPUs and threads (default
# 1), at most --max-running at once, and submits it (with --dry-run: prints it). --signal seconds
# (default 120) before --time (default 48:00:00) a task's run checkpoints and exits, and the task
# requeues itself to resume it, unless --no-requeue. Before anything runs, is printed or submitted,
# a run listed twice is refused, and so is a bad environment id or flag, found by each environment's
# flags through its script's own checks (about 3 s of imports; --no-check skips it).
set -euo pipefail

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }  # the comment above
die() { echo "sweep.sh: error: $*" >&2; exit 2; }
value() { [ -n "${2:-}" ] || die "$1 needs a value"; printf '%s\n' "$2"; }  # an option's value, or one error line

root=$(cd "$(dirname "$0")/.." && pwd)
case "${1:-}" in -h|--help) usage; exit 0 ;; esac
preset=${1:-}; [ $# -eq 0 ] || shift

jobs=$(nproc); dry_run=0; check=1; slurm=0; seeds=""; total=""; run_dir=""; only_envs=""; only_methods=""; extra=()
cpus=""; gpus=""; time_limit=""; partition=""; label=""; code=$root; max_running=""; signal_s=""; requeue=""
max_runs=10000
while [ $# -gt 0 ]; do
  case "$1" in
    --jobs) jobs=$(value "$@"); shift 2 ;;
    --dry-run) dry_run=1; shift ;;
    --no-check) check=0; shift ;;
    --slurm) slurm=1; shift ;;
    --seeds) seeds=$(value "$@"); shift 2 ;;
    --total-timesteps) total=$(value "$@"); shift 2 ;;
    --run-dir) run_dir=$(value "$@"); shift 2 ;;
    --envs) only_envs=$(value "$@"); shift 2 ;;
    --methods) only_methods=$(value "$@"); shift 2 ;;
    --cpus) cpus=$(value "$@"); shift 2 ;;
    --gpus) gpus=$(value "$@"); shift 2 ;;
    --time) time_limit=$(value "$@"); shift 2 ;;
    --partition) partition=$(value "$@"); shift 2 ;;
    --label) label=$(value "$@"); shift 2 ;;
    --code) code=$(value "$@"); shift 2 ;;
    --max-running) max_running=$(value "$@"); shift 2 ;;
    --max-runs) max_runs=$(value "$@"); shift 2 ;;
    --signal) signal_s=$(value "$@"); shift 2 ;;
    --no-requeue) requeue=0; shift ;;
    --) shift; extra=("$@"); break ;;
    *) die "unknown option '$1' (see --help)" ;;
  esac
done
for name in jobs total cpus max_running max_runs signal_s; do
  value=${!name}
  flag=${name/total/total-timesteps}; flag=${flag/max_running/max-running}; flag=${flag/max_runs/max-runs}
  flag=${flag/signal_s/signal}
  [ -z "$value" ] || [[ "$value" =~ ^[1-9][0-9]*$ ]] || die "--$flag must be a positive integer, got '$value'"
done
[ -z "$gpus" ] || [[ "$gpus" =~ ^[0-9]+$ ]] || die "--gpus must be a non-negative integer, got '$gpus'"
if [ "$slurm" = 0 ]; then
  for flag in gpus time_limit partition max_running signal_s requeue; do
    [ -z "${!flag}" ] || { flag=${flag/_limit/}; flag=${flag/max_running/max-running}; flag=${flag/signal_s/signal}
                           die "--${flag/requeue/no-requeue} is a Slurm option: it needs --slurm"; }
  done
fi
[ -z "$label" ] || [[ "$label" =~ ^[a-z0-9]+$ ]] || die "--label must be lower-case letters and digits, got '$label'"
for list in only_envs only_methods; do  # comma lists: no empty entry (a trailing comma, ",,")
  flag=--${list#only_}
  [ -z "${!list}" ] || [[ "${!list}" =~ ^[^,]+(,[^,]+)*$ ]] || die "$flag has an empty entry: '${!list}'"
done
for flag in "${extra[@]}"; do  # what the sweep sets for each run is its own; abbreviations count (argparse's)
  name=${flag%%=*}
  for own in --env-id --method --seed --total-timesteps --run-dir --run-name --resume; do
    [[ "$name" == --?* && "$own" == "$name"* ]] && die "$name after -- is set by the sweep for each run (use its options)"
  done
done
[ -f "$code/ppo_continuous_bae.py" ] || die "--code $code holds no ppo_continuous_bae.py"
code=$(cd "$code" && pwd)
[ -z "$time_limit" ] || [[ "$time_limit" =~ ^([0-9]+-)?[0-9]+(:[0-9]{2}){0,2}$ ]] \
  || die "--time must be Slurm's [D-]HH:MM:SS, got '$time_limit'"

case "$preset" in
  paper-procgen) script=ppo_procgen_bae.py; envs=(starpilot miner); default_seeds=3; default_total=25000000
                 preset_flags=() ;;  # the script picks the machine's fastest precision
  paper-dmc) script=ppo_continuous_bae.py; envs=(dm_control/quadruped-run-v0 dm_control/cartpole-three_poles-v0)
             default_seeds=10; default_total=2000000; preset_flags=() ;;
  paper-pybullet) script=ppo_continuous_bae.py; envs=(MinitaurBulletEnv-v0 HalfCheetahBulletEnv-v0)
                  default_seeds=5; default_total=2000000; preset_flags=() ;;
  smoke) script=ppo_continuous_bae.py; envs=(dm_control/cartpole-three_poles-v0); default_seeds=1
         default_total=128; preset_flags=(--num-steps 64 --num-minibatches 2 --update-epochs 1 --no-compile) ;;
  *) die "${preset:+unknown preset '$preset': }choose a preset: paper-procgen, paper-dmc, paper-pybullet or smoke" ;;
esac
# The methods are the script's own (its line METHODS = ("gae", ...)).
read -r -a methods <<< "$(sed -n 's/^METHODS = (\([^)]*\)).*/\1/p' "$code/$script" | tr -d '",')"
[ ${#methods[@]} -gt 0 ] || die "$code/$script has no METHODS line"
[ -z "$only_envs" ] || IFS=, read -r -a envs <<< "$only_envs"
if [ -n "$only_methods" ]; then
  IFS=, read -r -a chosen <<< "$only_methods"
  for method in "${chosen[@]}"; do
    [[ " ${methods[*]} " == *" $method "* ]] || die "unknown method '$method' (choose from: ${methods[*]})"
  done
  methods=("${chosen[@]}")
fi
seeds=${seeds:-$default_seeds}
case "$seeds" in
  *-*) [[ "$seeds" =~ ^([1-9][0-9]*)-([1-9][0-9]*)$ ]] || die "--seeds A-B needs 1 <= A <= B, got '$seeds'"
       ends=("${BASH_REMATCH[1]}" "${BASH_REMATCH[2]}") ;;
  *,*) [[ "$seeds" =~ ^[1-9][0-9]*(,[1-9][0-9]*)+$ ]] || die "--seeds must be N, A-B or a comma list, got '$seeds'"
       IFS=, read -r -a ends <<< "$seeds" ;;
  *) [[ "$seeds" =~ ^[1-9][0-9]*$ ]] || die "--seeds must be N, A-B or a comma list, got '$seeds'"
     ends=("$seeds") ;;
esac
# Every seed in the script's own range (its line SEED_RANGE = "[0, END)"), compared as digits: no overflow.
seed_end=$(sed -n 's/^SEED_RANGE = "\[0, \([0-9]*\))".*/\1/p' "$code/$script"); seed_end=${seed_end:-1073741824}
for seed in "${ends[@]}"; do
  { [ ${#seed} -lt ${#seed_end} ] || { [ ${#seed} -eq ${#seed_end} ] && [[ "$seed" < "$seed_end" ]]; }; } \
    || die "--seeds: seed $seed is outside $script's range [0, $seed_end)"
done
case "$seeds" in
  *-*) [ "${ends[0]}" -le "${ends[1]}" ] || die "--seeds A-B needs 1 <= A <= B, got '$seeds'"
       count=$(( ends[1] - ends[0] + 1 )) ;;
  *,*) count=${#ends[@]} ;;
  *) count=$seeds ;;
esac
runs=$(( count * ${#envs[@]} * ${#methods[@]} ))
[ "$runs" -le "$max_runs" ] || die "$runs runs (${#envs[@]} environments x ${#methods[@]} methods x $count seeds): \
more than --max-runs $max_runs"
case "$seeds" in
  *-*) seed_list=$(seq "${ends[0]}" "${ends[1]}") ;;
  *,*) seed_list=${seeds//,/ } ;;
  *) seed_list=$(seq 1 "$seeds") ;;
esac
total=${total:-$default_total}
run_dir=$(realpath -m "${run_dir:-runs/$preset}")  # absolute: a job runs wherever Slurm starts it
python=${PYTHON:-}
if [ -z "$python" ]; then
  if [ -x "$code/.venv/bin/python" ]; then python=$code/.venv/bin/python; else python=python3; fi
fi
# Parallel runs share the cores: each gets its share of threads. A Slurm task gets --cpus (default 1).
threads=$(( $(nproc) / jobs )); [ "$threads" -ge 1 ] || threads=1
[ "$slurm" = 1 ] && threads=1
[ -n "$cpus" ] && threads=$cpus

names=(); commands=(); run_envs=(); run_methods=(); run_seeds=()
for env in "${envs[@]}"; do
  for seed in $seed_list; do
    for method in "${methods[@]}"; do
      name="${env//\//-}__${method}${label:+-$label}__${seed}"
      cmd=("$python" "$code/$script" --env-id "$env" --method "$method" --seed "$seed"
           --total-timesteps "$total" --run-dir "$run_dir" --run-name "$name" --resume auto
           --num-threads "$threads" "${preset_flags[@]}" "${extra[@]}")
      names+=("$name"); commands+=("$(printf '%q ' "${cmd[@]}")")
      run_envs+=("$env"); run_methods+=("$method"); run_seeds+=("$seed")
    done
  done
done

# No run twice; each environment's flags through its script's parse_args (environment id, value ranges, the
# extra flags), one error line for the first bad one. Scripts without build_parser (older --code) go unchecked.
listed=" "
for name in "${names[@]}"; do
  [[ "$listed" == *" $name "* ]] && die "the run $name is listed twice (a repeated method or seed)"
  listed+="$name "
done
# A run marked finished (<name>.done) is skipped only if it ran the sweep's settings: the arguments saved in its
# model.pt or newest checkpoint, compared by the script's own argument_conflicts (as --resume auto compares
# them), and its --total-timesteps, which a marker restored empty (collect_runs.sh --restore) takes from them.
marked=""
for i in "${!names[@]}"; do
  [ -e "$run_dir/logs/${names[$i]}.done" ] && marked+="${names[$i]} ${run_envs[$i]} ${run_methods[$i]} ${run_seeds[$i]}"$'\n'
done
checker=python3; [ -x "$code/.venv/bin/python" ] && checker=$code/.venv/bin/python
[ "$check" = 0 ] || SWEEP_MARKED=$marked SWEEP_RUN_DIR=$run_dir SWEEP_DRY_RUN=$dry_run SWEEP_ROOT=$root "$checker" - "$code" "$script" \
  "${envs[@]}" -- "${methods[@]}" -- --total-timesteps "$total" "${preset_flags[@]}" "${extra[@]}" <<'EOF' || exit 2
import ast, glob, importlib, os, re, signal, sys


def interrupted(*_):  # os._exit: an exception raised inside torch's C++ import code would abort with its traceback
    sys.stderr.write("sweep.sh: interrupted while checking the runs' flags: nothing started\n")
    os._exit(1)


signal.signal(signal.SIGINT, interrupted)
code, script, rest = sys.argv[1], sys.argv[2], sys.argv[3:]
envs, rest = rest[: rest.index("--")], rest[rest.index("--") + 1 :]
methods, flags = rest[: rest.index("--")], rest[rest.index("--") + 1 :]
sys.path.insert(0, code)
try:
    module = importlib.import_module(script[: -len(".py")])
except ImportError as e:
    sys.exit(print(f"sweep.sh: note: the runs' flags are not checked ({e})", file=sys.stderr))
if hasattr(module, "build_parser"):
    for env in envs:
        for method in methods:  # a flag one of the methods would not use is refused
            module.parse_args(["--env-id", env, "--method", method, *flags])
run_dir = os.environ["SWEEP_RUN_DIR"]


def logged_arguments(folder):
    """The arguments a run logged at its fresh start (its hyperparameters table), where it kept no model or
    checkpoint (a finished run collected without --save-model)."""
    sys.path.insert(0, os.path.join(os.environ["SWEEP_ROOT"], "scripts"))
    from tensorboard_logs import read_texts

    texts = read_texts(folder, "hyperparameters")
    if not texts:
        raise ValueError(f"{folder} holds no model.pt, checkpoint or logged hyperparameters")
    recorded = {}
    for key, value in re.findall(r"^\|([^|]+)\|([^|]*)\|$", texts[0][1], re.MULTILINE)[2:]:  # past the header
        try:
            recorded[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            recorded[key] = value
    return recorded


update = lambda path: int(re.search(r"update_(\d+)\.pt$", path)[1])  # noqa: E731
for line in os.environ["SWEEP_MARKED"].splitlines() if hasattr(module, "argument_conflicts") else []:
    name, env, method, seed = line.split()
    marker, folder = os.path.join(run_dir, "logs", f"{name}.done"), os.path.join(run_dir, name)
    saved = sorted(glob.glob(os.path.join(folder, "checkpoints", "update_*.pt")), key=update, reverse=True)
    saved = [path for path in [os.path.join(folder, "model.pt")] if os.path.exists(path)] + saved
    try:
        recorded = module.load_checkpoint(saved[0])["args"] if saved else logged_arguments(folder)
    except (module.CheckpointError, ValueError, OSError) as e:
        sys.exit(f"sweep.sh: error: {name} is marked finished, but its arguments cannot be read: {e}")
    saved = saved or [f"{folder}'s event files"]
    current = vars(module.parse_args(["--env-id", env, "--method", method, "--seed", seed, *flags]))
    reached = open(marker).read().strip()
    if not reached and os.environ["SWEEP_DRY_RUN"] == "0":  # restored without content: from the run's own files
        with open(f"{marker}.tmp", "w") as f:
            f.write(f"{recorded['total_timesteps']}\n")
        os.replace(f"{marker}.tmp", marker)
    if int(reached or recorded["total_timesteps"]) < current["total_timesteps"]:
        continue  # not finished at this budget: it goes on from its checkpoint (or its script says why not)
    conflicts = module.argument_conflicts(recorded, current)
    if recorded["total_timesteps"] != current["total_timesteps"] and not any("--total-timesteps" in c for c in conflicts):
        conflicts.append(f"--total-timesteps {current['total_timesteps']} (run: {recorded['total_timesteps']})")
    if conflicts:
        sys.exit(
            f"sweep.sh: error: {name} is marked finished but ran other settings: {'; '.join(conflicts)} "
            f"({saved[0]}; move the run aside, or sweep with its settings)"
        )
EOF

slurm_job() {
  echo "#!/usr/bin/env bash"
  echo "#SBATCH --job-name=bae-$preset"
  echo "#SBATCH --array=0-$(( ${#commands[@]} - 1 ))${max_running:+%$max_running}"
  echo "#SBATCH --cpus-per-task=$threads"
  [ "${gpus:-0}" -gt 0 ] && echo "#SBATCH --gres=gpu:$gpus"
  echo "#SBATCH --time=${time_limit:-48:00:00}"
  [ -n "$partition" ] && echo "#SBATCH --partition=$partition"
  echo "#SBATCH --output=$run_dir/logs/slurm-%A_%a.log"
  echo "#SBATCH --open-mode=append"
  echo "#SBATCH --signal=B:USR1@${signal_s:-120}"
  [ "${requeue:-1}" = 1 ] && echo "#SBATCH --requeue"
  cat <<'EOF'
# Without B: Slurm would signal job steps only, and the run, started by this shell, would get nothing
# before the limit. With it, this shell gets USR1 --signal seconds before the limit, forwards SIGTERM to
# the run and waits: the run finishes its update, writes a checkpoint and exits 143; the task then
# requeues itself and, started again, resumes from that checkpoint (--resume auto). A SIGTERM from
# scancel or from the limit itself is forwarded too, without a requeue. The run stays this shell's
# child throughout, so nothing outlives the job.
set -uo pipefail
EOF
  echo "export OMP_NUM_THREADS=$threads MKL_NUM_THREADS=$threads"
  echo "requeue=${requeue:-1} total=$total"
  printf 'logs=%q\n' "$run_dir/logs"
  echo "names=(${names[*]})"
  echo "commands=("
  for c in "${commands[@]}"; do printf '  %q\n' "$c"; done
  echo ")"
  cat <<'EOF'
name=${names[$SLURM_ARRAY_TASK_ID]}
log="$logs/$name.log"
marker="$logs/$name.done"  # holds the total a run reached; empty where written before totals were kept
[ -e "$marker" ] && { [ ! -s "$marker" ] || [ "$(cat "$marker")" -ge "$total" ]; } \
  && { echo "$name finished already"; exit 0; }
stamp() { echo "[sweep.slurm $(date -u +%Y-%m-%dT%H:%M:%S) job $SLURM_JOB_ID, start ${SLURM_RESTART_COUNT:-0}] $*" >> "$log"; }
stamp "task $SLURM_ARRAY_TASK_ID starts $name"
eval "exec ${commands[$SLURM_ARRAY_TASK_ID]}" >> "$log" 2>&1 &  # the background shell becomes the run
run=$!
near_limit=0
trap 'near_limit=1; stamp "USR1: the time limit is near; SIGTERM to the run"; kill -TERM $run 2> /dev/null' USR1
trap 'stamp "SIGTERM; passed on to the run"; kill -TERM $run 2> /dev/null' TERM
while true; do  # a trapped signal ends wait early; wait again until the run has exited
  wait $run; status=$?
  kill -0 $run 2> /dev/null || break
done
if [ "$status" = 0 ]; then
  echo "$total" > "$marker"
  stamp "finished"
elif [ "$status" = 143 ] && [ "$near_limit" = 1 ] && [ "$requeue" = 1 ]; then
  stamp "stopped at its checkpoint before the time limit: requeued"
  scontrol requeue "$SLURM_JOB_ID" >> "$log" 2>&1 || stamp "scontrol requeue failed: submit the sweep again to resume it"
else
  stamp "exit status $status"
fi
exit "$status"
EOF
}

if [ "$dry_run" = 1 ]; then
  if [ "$slurm" = 1 ]; then slurm_job; else printf '%s\n' "${commands[@]}"; fi
  exit 0
fi

mkdir -p "$run_dir/logs"
if [ "$slurm" = 1 ]; then
  job="$run_dir/sweep.slurm"
  slurm_job > "$job.tmp" && mv "$job.tmp" "$job"
  echo "wrote $job (${#commands[@]} array tasks)"
  if command -v sbatch > /dev/null; then sbatch "$job"; else echo "sbatch not found: submit it with 'sbatch $job'"; fi
  exit 0
fi

export OMP_NUM_THREADS=$threads MKL_NUM_THREADS=$threads
finished() {  # <name>.done holds the total the run reached (empty: written before totals were kept)
  local marker="$run_dir/logs/$1.done"
  [ -e "$marker" ] && { [ ! -s "$marker" ] || [ "$(cat "$marker")" -ge "$total" ]; }
}
run_one() {  # in its own background shell, which holds the run's lock until the run exits
  local name=$1 cmd=$2 status=0 aside
  trap true INT TERM  # the run gets the signal too: wait for its checkpoint and exit status
  exec 9>> "$run_dir/logs/$name.lock"
  if ! flock -n 9; then echo "skip    $name (running in another sweep)"; return 0; fi
  if finished "$name"; then echo "skip    $name (finished)"; return 0; fi
  rm -f "$run_dir/logs/$name.failed"
  if [ -d "$run_dir/$name" ] && ! compgen -G "$run_dir/$name/checkpoints/update_*.pt" > /dev/null; then
    aside="$run_dir/$name.partial-$(date +%Y%m%dT%H%M%S)"  # stopped before its first checkpoint: start afresh
    mv "$run_dir/$name" "$aside"
    echo "[sweep.sh $(date -u +%Y-%m-%dT%H:%M:%S)] no checkpoint to resume: the partial run moved to $aside" \
      >> "$run_dir/logs/$name.log"
  fi
  echo "start   $name"
  eval "$cmd" >> "$run_dir/logs/$name.log" 2>&1 || status=$?
  if [ "$status" = 0 ]; then
    echo "$total" > "$run_dir/logs/$name.done"; echo "done    $name"
  elif [ "$status" = 130 ] || [ "$status" = 143 ]; then
    echo "stopped $name (signal; it resumes from its checkpoint when the sweep starts again)"
  else
    touch "$run_dir/logs/$name.failed"; echo "FAILED  $name (exit $status; see $run_dir/logs/$name.log)"
  fi
}
stopping=0
trap 'stopping=1; echo "sweep.sh: signal: no new run starts; the running ones checkpoint and stop"' INT TERM
started=()
for i in "${!commands[@]}"; do
  name=${names[$i]}
  if finished "$name"; then echo "skip    $name (finished)"; continue; fi
  while [ "$stopping" = 0 ] && [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do wait -n || true; done
  [ "$stopping" = 0 ] || break
  started+=("$name")
  run_one "$name" "${commands[$i]}" &
done
while [ "$(jobs -rp | wc -l)" -gt 0 ]; do wait || true; done  # a trapped signal ends wait early
shown() { case "$1" in "$PWD"/*) echo "${1#"$PWD"/}" ;; *) echo "$1" ;; esac; }  # as typed from here
tensorboard=tensorboard; [[ "$python" == */* ]] && [ -x "$(dirname "$python")/tensorboard" ] \
  && tensorboard=$(shown "$(dirname "$python")/tensorboard")
echo "figures and tables: $(shown "$python") $(shown "$root/scripts/plot.py") $(shown "$run_dir") --out $(shown "$run_dir")/figures"
echo "curves: $tensorboard --logdir $(shown "$run_dir")"
failed=0; elsewhere=0
for name in "${started[@]}"; do
  if [ -e "$run_dir/logs/$name.failed" ]; then failed=$((failed + 1))
  elif ! finished "$name"; then elsewhere=$((elsewhere + 1)); fi
done
[ "$failed" = 0 ] || { echo "sweep.sh: $failed runs failed" >&2; exit 1; }
[ "$stopping" = 0 ] || { echo "sweep.sh: stopped by a signal; start it again to resume"; exit 130; }
[ "$elsewhere" = 0 ] || { echo "sweep.sh: another sweep under $run_dir is running $elsewhere of these runs"; exit 0; }
echo "all ${#commands[@]} runs of $preset finished under $run_dir"
