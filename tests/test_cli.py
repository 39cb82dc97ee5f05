import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from services import cli

ROOT = Path(__file__).resolve().parents[1]


def test_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: planrl" in out
    for name in cli.COMMANDS:
        assert name in out


def test_unknown_command_is_a_clear_error(capsys):
    assert cli.main(["no-such-command"]) == 2
    assert "unknown command 'no-such-command'" in capsys.readouterr().err


def test_every_command_module_has_main():
    import importlib

    for module, _ in cli.COMMANDS.values():
        assert callable(importlib.import_module(module).main)


def test_console_script_runs():
    result = subprocess.run(
        [sys.executable, "-m", "services.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "commands:" in result.stdout


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_make_installs_into_a_venv_of_its_own_and_runs_from_it(tmp_path):
    # a system Python that is externally managed refuses pip: the quick start must never install into it
    venv = tmp_path / "venv"
    command = ["make", "-n", "-C", str(ROOT), "test", "train", f"VENV={venv}", "PYTHON=python3"]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    lines = [line.strip() for line in result.stdout.splitlines()]
    assert f"python3 -m venv --system-site-packages {venv}" in lines
    pip = [line for line in lines if " -m pip " in line]
    assert pip == [f"{venv}/bin/python -m pip install --quiet torch==2.13.0",
                   f"{venv}/bin/python -m pip install --quiet -e '.[dev]'"]  # torch first: the build on disk
    assert f"{venv}/bin/python -m pytest" in lines and f"{venv}/bin/python -m services.cli up" in lines
