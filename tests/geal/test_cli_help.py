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


def _leaf_parsers(parser, name="geal"):
    """(name, parser) of every command that runs something: subcommands and their actions."""
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(name, parser)]
    found = []
    for sub in subs:
        for child_name, child in sub.choices.items():
            found += _leaf_parsers(child, f"{name} {child_name}")
    return found


def test_every_option_of_every_command_has_help_text_and_debug_exists():
    leaves = _leaf_parsers(build_parser())
    assert {"geal data info", "geal data synth", "geal data preview", "geal predict"} <= {n for n, _ in leaves}
    for name, parser in leaves:
        options = {s for a in parser._actions for s in a.option_strings}
        assert "--debug" in options, f"`{name}` has no --debug"
        for action in parser._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"`{name} {action.option_strings[0]}` has no help text"


def test_data_debug_shows_the_traceback(tmp_path, capsys):
    from geal import cli

    assert cli.main(["data", "info", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err
    with pytest.raises((FileNotFoundError, ValueError)):
        cli.main(["data", "info", str(tmp_path), "--debug"])
