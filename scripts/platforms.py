"""The platforms the runs ran on: for each run folder, its code (git_commit) and, for every start and resume, the
CPU model, torch's CPU capability, whether bfloat16 is native, the device (and Procgen's precision), as the
training scripts log them (the text `platform`; runs of code before it say "not logged").

    python scripts/platforms.py RUN_OR_RUNS_DIR ...

A comparison whose runs changed platform shows it here, without comparing trajectories.
"""

import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tensorboard_logs import read_texts  # noqa: E402


def run_folders(paths):
    """The run folders (those holding event files) among paths and their subfolders, by name."""
    found = set()
    for path in paths:
        for folder, _, files in os.walk(path):
            if any("tfevents" in name for name in files):
                found.add(folder)
    return sorted(found)


def platform_rows(folder):
    """[(run, commit, step, platform)] of one run folder: one row per logged start, or one 'not logged'."""
    hyperparameters = read_texts(folder, "hyperparameters")
    commit = re.search(r"\|git_commit\|([^|]*)\|", hyperparameters[0][1]) if hyperparameters else None
    commit = commit.group(1) if commit else "not logged"
    starts = read_texts(folder, "platform") or [("", "not logged")]
    return [(os.path.basename(folder), commit, step, text) for step, text in starts]


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", help="run folders, or folders of them")
    args = p.parse_args()
    missing = [path for path in args.paths if not os.path.isdir(path)]
    if missing:
        p.exit(2, f"platforms.py: error: {missing[0]} is not a folder\n")
    folders = run_folders(args.paths)
    if not folders:
        p.exit(2, f"platforms.py: error: no event files under {', '.join(args.paths)}\n")
    try:  # every file read before the table is printed: a damaged one is one line
        rows = [row for folder in folders for row in platform_rows(folder)]
    except ValueError as e:
        p.exit(2, f"platforms.py: error: {e}\n")
    print("| run | code | from step | platform |\n|---|---|---|---|")
    for run, commit, step, text in rows:
        print(f"| {run} | {commit} | {step} | {text} |")


if __name__ == "__main__":
    main()
