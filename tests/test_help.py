"""Every script a user runs answers --help: its usage on stdout, exit status 0, nothing on stderr."""

import glob
import os
import re
import subprocess
import sys

import pytest

from conftest import ROOT

SCRIPTS = sorted(
    os.path.relpath(path, ROOT)
    for pattern in ("ppo_*.py", "scripts/*.py", "scripts/*.sh")
    for path in glob.glob(os.path.join(ROOT, pattern))
    if not path.endswith("tensorboard_logs.py")  # a module the scripts import, not a command
)


def test_the_scripts_are_found():
    assert {"ppo_continuous_bae.py", "scripts/sweep.sh", "scripts/paper_claims.py"} <= set(SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS)
def test_help(script):
    command = ["bash"] if script.endswith(".sh") else [sys.executable]
    result = subprocess.run([*command, script, "--help"], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    if script.endswith(".sh"):  # the usage is the header comment, whose first line says what the script does
        with open(os.path.join(ROOT, script)) as f:
            assert result.stdout.startswith(f.read().splitlines()[1].removeprefix("# "))
    else:
        assert result.stdout.startswith("usage: ")
        flat = " ".join(result.stdout.split())  # argparse wraps help lines
        assert "(default: None)" not in flat, "a default printed as None"
        entries = re.split(r"\n  (?=-)", result.stdout)  # one per option: its flags, then its wrapped help
        assert not [entry for entry in entries if entry.count("(default:") > 1], "a default printed twice"


# The positional arguments (and required options) a script needs before argparse looks at its other flags.
NEEDED = {
    "scripts/bae_diagnostics.py": ["runs"],
    "scripts/evaluate.py": ["model.pt"],
    "scripts/paper_claims.py": ["results"],
    "scripts/platforms.py": ["runs"],
    "scripts/plot.py": ["runs", "--out", "figures"],
    "scripts/published_ppo.py": ["runs"],
}
# The benchmarks that pass the flags they do not know on to a training script, which refuses them.
PASSED_ON = {"scripts/bench_continuous.py": "ppo_continuous_bae.py", "scripts/bench_procgen.py": "ppo_procgen_bae.py"}


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s.endswith(".py")])
def test_a_shortened_flag_is_refused_in_one_line_that_names_the_flag_meant(script):
    """No script takes an abbreviation (argparse's allow_abbrev, whose `--hel` would print the help): it is one
    error line, exit status 2, before anything runs."""
    result = subprocess.run(
        [sys.executable, script, *NEEDED.get(script, []), "--hel"], capture_output=True, text=True, cwd=ROOT
    )
    name = PASSED_ON.get(script, os.path.basename(script))
    assert (result.returncode, result.stdout) == (2, "")
    assert result.stderr == f"{name}: error: unrecognized arguments: --hel; did you mean --help? (see --help)\n"


@pytest.mark.parametrize("script", [s for s in SCRIPTS if s.endswith(".sh")])
@pytest.mark.parametrize("args", [[], ["--hel"]])
def test_a_shell_scripts_missing_argument_or_unknown_option_is_one_error_line(script, args):
    result = subprocess.run(["bash", script, *args], capture_output=True, text=True, cwd=ROOT)
    assert (result.returncode, result.stdout) == (2, "")
    assert len(result.stderr.splitlines()) == 1 and result.stderr.startswith(f"{os.path.basename(script)}: error: ")


@pytest.mark.parametrize(
    "command,message",
    [
        (["scripts/sweep.sh", "smoke", "--jobs"], "sweep.sh: error: --jobs needs a value\n"),
        (["scripts/sweep.sh", "smoke", "--run-dir", ""], "sweep.sh: error: --run-dir needs a value\n"),
        (["scripts/paper_budget.sh", "--code"], "paper_budget.sh: error: --code needs a value\n"),
    ],
)
def test_an_option_without_its_value_is_one_error_line(command, message):
    result = subprocess.run(["bash", *command], capture_output=True, text=True, cwd=ROOT)
    assert (result.returncode, result.stdout, result.stderr) == (2, "", message)


DOCS = [
    "README.md",
    *sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "docs", "**", "*.md"), recursive=True)),
]
SCRIPT_WORD = re.compile(r"(?:^|(?<=[\s(`]))((?:\./)?(?:scripts/\w+\.(?:py|sh)|ppo_\w+_bae\.py))(?=[\s`)]|$)")


def shown_commands():
    """(where, interpreter, script) of each script a doc shows being run: in the Markdown files' code blocks
    (indented or fenced) and code spans, and in the Makefile's comments and recipes; the interpreter is the word
    before the script ('' where the script is the command itself)."""
    found = []
    for doc in DOCS:
        fenced = False
        for number, line in enumerate(open(os.path.join(ROOT, doc)), start=1):
            fenced ^= line.lstrip().startswith("```")
            if fenced or line.startswith("    "):
                found.append((f"{doc}:{number}", line))
            else:  # a command in running text: a code span that starts with a script and goes on with its flags
                found += [(f"{doc}:{number}", span) for span in re.findall(r"`([^`]+ [^`]*)`", line)]
    for number, line in enumerate(open(os.path.join(ROOT, "Makefile")), start=1):
        if line.startswith(("#", "\t")):
            found.append((f"Makefile:{number}", line))
    commands = []
    for where, line in found:
        for match in SCRIPT_WORD.finditer(line):
            before = line[: match.start()].split()
            commands.append((where, before[-1] if before else "", match.group(1)))
    return commands


def test_every_command_the_docs_show_runs_as_written():
    """A shown script exists and answers --help the way the line runs it: a Python script through the project's
    Python (.venv/bin/python, or $(PY) in the Makefile), a shell script with its run bit or through bash."""
    commands = shown_commands()
    assert len(commands) > 20, commands
    wrong, checked = [], set()
    for where, interpreter, script in commands:
        path = os.path.join(ROOT, script)
        python = interpreter in (".venv/bin/python", "$(PY)")
        if not os.path.isfile(path):
            wrong.append(f"{where}: {script} does not exist")
        elif script.endswith(".py") and not python:
            wrong.append(f"{where}: {script} shown after {interpreter!r}, not .venv/bin/python")
        elif script.endswith(".sh") and interpreter != "bash" and not os.access(path, os.X_OK):
            wrong.append(f"{where}: {script} has no run bit")
        elif (python, script) not in checked:
            checked.add((python, script))
            command = [sys.executable, script] if python else ["bash", script]
            result = subprocess.run([*command, "--help"], capture_output=True, text=True, cwd=ROOT)
            if result.returncode != 0:
                wrong.append(f"{where}: {script} --help exits {result.returncode}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.slow
def test_the_commands_a_run_and_a_sweep_print_at_their_end_run_as_printed(tmp_path):
    """The tensorboard of the Python that ran the script, shown relative to the working folder (it was
    'tensorboard', not on the PATH); a sweep's plot.py and tensorboard commands; and --resume auto with nothing
    to resume says it starts fresh."""
    script = os.path.join(ROOT, "ppo_continuous_bae.py")
    tiny = ["--num-steps", "64", "--num-minibatches", "2", "--update-epochs", "1", "--no-compile"]
    run = subprocess.run(
        [sys.executable, script, *tiny, "--total-timesteps", "64", "--run-dir", "runs", "--run-name", "a"]
        + ["--resume", "auto"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    assert "--resume auto: no checkpoint of run a under runs: starting it fresh" in run.stdout
    last = run.stdout.strip().splitlines()[-1]
    tensorboard, logdir = last.split("to view them: ")[1].rstrip(")").split(" --logdir ")
    assert logdir == os.path.join("runs", "a") and os.path.isdir(tmp_path / logdir)
    assert os.path.samefile(os.path.join(tmp_path, tensorboard), os.path.join(sys.prefix, "bin", "tensorboard"))
    sweep = subprocess.run(
        ["bash", os.path.join(ROOT, "scripts", "sweep.sh"), "smoke", "--methods", "gae", "--seeds", "1"]
        + ["--run-dir", str(tmp_path / "sweep")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHON": sys.executable},
    )
    assert sweep.returncode == 0, sweep.stderr
    lines = dict(line.split(": ", 1) for line in sweep.stdout.splitlines() if line.startswith(("figures", "curves")))
    plot = subprocess.run(lines["figures and tables"].split(), capture_output=True, text=True, cwd=tmp_path)
    assert plot.returncode == 0 and (tmp_path / "sweep" / "figures" / "results.md").exists(), plot.stderr
    tensorboard, logdir = lines["curves"].split(" --logdir ")
    assert logdir == "sweep" and os.access(os.path.join(tmp_path, tensorboard), os.X_OK)
