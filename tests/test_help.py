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
