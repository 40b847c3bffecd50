"""Every `geal` subcommand answers --help: exit status 0, its own usage line, and its options named."""
import shutil
import subprocess
import sys

import pytest

from geal.cli import COMMANDS, build_parser

# Options each subcommand's help must name (the interface the issues and README promise).
EXPECTED_OPTIONS = {
    "quickstart": [],
    "train": ["--stage", "--config"],
    "eval": ["--checkpoint", "--data", "--split", "--corrupt", "--out", "--batch-size", "--ablation", "--mode"],
    "predict": ["--checkpoint", "--points", "--question", "--object-class", "--out"],
    "corrupt": [],
    "render": [],
    "data": [],
    "bench": ["--out"],
}


def _help_text(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([command, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_subcommand_help_exits_zero_and_names_its_options(command, capsys):
    text = _help_text(command, capsys)
    assert f"usage: geal {command}" in text
    # A placeholder says "not yet implemented": a real subcommand describes itself.
    assert "not yet implemented" not in text, f"`geal {command}` is still a placeholder"
    for option in EXPECTED_OPTIONS[command]:
        assert option in text, f"`geal {command} --help` does not mention {option}"


def test_top_level_help_lists_every_subcommand():
    result = subprocess.run([sys.executable, "-m", "geal.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for command in COMMANDS:
        assert command in result.stdout


def test_installed_console_script_runs_a_subcommand_help():
    # The `geal` entry point installed by the package (pip install -e .), in a fresh process.
    executable = shutil.which("geal")
    assert executable is not None, "the `geal` console script is not installed (pip install -e .)"
    result = subprocess.run([executable, "predict", "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "--question" in result.stdout
