"""One vocabulary across the command line (issue 18, items 2 and 5).

Walks every `warpgrain` command (through the Typer app's click tree) and `python -m optimize` (its
argparse parser), renders each `--help` in-process and checks what a newcomer meets on all of them:
the shared option names are spelled one way (`--t-max`, `--A`, `--record/--no-record`,
`--weights`), old spellings still run but are hidden, flags show no value type (no `--help
<bool>`), arguments read POLY and not `{poly}`, every option says what it does, error messages name
the option as it is typed, and each long command states its run time on this box.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from typing import Any

import pytest
import typer.main
from cli_helpers import run_cli
from typer.testing import CliRunner

from optimize.__main__ import build_parser
from optimize.__main__ import main as optimize_main
from warpgrain.cli import app

LONG_COMMANDS = (
    "pluviate",
    "study rve",
    "study ellipses",
    "sweep rca",
    "library build",
    "vae train",
)
"""Commands that take minutes to days on their defaults; `python -m optimize` is checked too."""

RUN_TIME = re.compile(r"Run time on this 2-core CPU box[^:]*:.*?\d+(\.\d+)? ?(s|min|h|CPU-[smh]+)\b", re.S)

OPTION_NAME = re.compile(r"^--([a-z0-9]+(-[a-z0-9]+)*|R|C|A)$")
"""Lower-case, hyphenated long options; the descriptor targets keep the paper's capitals."""

RETIRED = {
    "--a": "--A",
    "--no-recording": "--no-record",
    "--recording": "--record",
    "--vae": "--weights",
    "--t_max": "--t-max",
    "--tmax": "--t-max",
}
"""Spellings that may still be accepted but must not be shown: retired name -> the shared one."""


def _commands() -> Iterator[tuple[str, Any]]:
    def walk(cmd: Any, path: list[str]) -> Iterator[tuple[str, Any]]:
        yield " ".join(path), cmd
        for name, sub in sorted(getattr(cmd, "commands", {}).items()):
            yield from walk(sub, [*path, name])

    yield from walk(typer.main.get_command(app), [])


COMMANDS = dict(_commands())


def _help(path: str) -> str:
    result = CliRunner().invoke(app, [*path.split(), "--help"], env={"COLUMNS": "200"}, terminal_width=200)
    assert result.exit_code == 0, result.output
    return result.output


def _options(cmd: Any) -> list[Any]:
    # Typer vendors its own click, so its parameters are not `click.Option` instances.
    return [p for p in cmd.params if p.param_type_name == "option"]


def _visible_options(cmd: Any) -> list[Any]:
    return [p for p in _options(cmd) if not p.hidden]


def _optimize_actions() -> list[argparse.Action]:
    return [a for a in build_parser()._actions if a.help != argparse.SUPPRESS and a.option_strings]


def test_every_command_is_walked() -> None:
    assert {"", "pluviate", "clone", "describe", "vae decode", "sweep rca", "plot gallery"} <= set(COMMANDS)
    assert len(_visible_options(COMMANDS["pluviate"])) > 10 and len(_optimize_actions()) > 10


@pytest.mark.parametrize("path", sorted(COMMANDS))
def test_help_shows_no_flag_type_and_plain_argument_names(path: str) -> None:
    text = _help(path)
    assert "<bool>" not in text, f"warpgrain {path} --help shows a flag as taking a value"
    usage = next(line for line in text.splitlines() if "Usage:" in line)
    assert not re.search(r"\{\w+\}", usage), f"usage line of warpgrain {path}: {usage.strip()}"


@pytest.mark.parametrize("path", sorted(COMMANDS))
def test_every_option_and_argument_has_help(path: str) -> None:
    for param in COMMANDS[path].params:
        if not getattr(param, "hidden", False):
            assert (getattr(param, "help", None) or "").strip(), f"warpgrain {path}: {param.name} has no help"


def test_every_optimize_option_has_help() -> None:
    for action in _optimize_actions():
        assert (action.help or "").strip(), f"python -m optimize {action.option_strings}: no help"


def test_option_names_share_one_spelling() -> None:
    shown: dict[str, list[str]] = {}
    for path, cmd in COMMANDS.items():
        for opt in _visible_options(cmd):
            for name in [*opt.opts, *opt.secondary_opts]:
                shown.setdefault(name, []).append(f"warpgrain {path}")
    for action in _optimize_actions():
        for name in action.option_strings:
            shown.setdefault(name, []).append("python -m optimize")
    bad_case = sorted(n for n in shown if n.startswith("--") and not OPTION_NAME.match(n))
    assert not bad_case, f"options not lower-case-hyphenated: {bad_case}"
    retired = {n: (RETIRED[n], shown[n]) for n in shown if n in RETIRED}
    assert not retired, f"retired spellings shown in --help (name: (use, where)): {retired}"


def test_switches_are_pairs_or_plain_flags() -> None:
    """A switch is `--x/--no-x` or a one-way flag; never two unrelated names for on and off."""
    for path, cmd in COMMANDS.items():
        for opt in _visible_options(cmd):
            if opt.is_flag and opt.secondary_opts:
                assert opt.secondary_opts == [opt.opts[0].replace("--", "--no-", 1)], (path, opt.opts)
    record = next(a for a in build_parser()._actions if "--record" in a.option_strings)
    assert record.option_strings == ["--record", "--no-record"]


def test_retired_spellings_still_run() -> None:
    parser = build_parser()
    assert parser.parse_args(["--no-recording"]).record is False
    assert parser.parse_args(["--no-record"]).record is False and parser.parse_args([]).record is True
    assert parser.parse_args(["--vae", "v.pt"]).vae == parser.parse_args(["--weights", "v.pt"]).vae == "v.pt"
    ellipses = COMMANDS["study ellipses"]
    assert any("--a" in p.opts and p.hidden for p in _options(ellipses))


@pytest.mark.parametrize("path", LONG_COMMANDS)
def test_long_commands_state_their_run_time(path: str) -> None:
    assert RUN_TIME.search(" ".join(_help(path).split())), f"warpgrain {path} --help gives no run time"


def test_optimize_states_its_run_time() -> None:
    assert RUN_TIME.search(" ".join(build_parser().format_help().split()))


@pytest.mark.parametrize(
    "argv",
    [
        ["pluviate", "--shape", "data/examples/bean.csv", "--t-max", "nan", "--out", "OUT"],
        ["study", "rve", "--t-max", "-1", "--out", "OUT"],
        ["study", "ellipses", "--t-max", "nan", "--out", "OUT"],
        ["sweep", "rca", "--library", "data/library/rca.sqlite", "--store", "OUT/s.sqlite", "--t-max", "nan"],
    ],
    ids=lambda argv: " ".join(argv[:2]),
)
def test_messages_name_the_option_as_typed(monkeypatch, capsys, tmp_path, argv: list[str]) -> None:
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    argv = [str(root / a) if a.startswith("data/") else a.replace("OUT", str(tmp_path / "o")) for a in argv]
    code, _, err = run_cli(monkeypatch, capsys, *argv)
    assert code == 2 and err.startswith("error: --t-max ") and "t_max" not in err, err


def test_optimize_messages_name_the_option_as_typed(capsys, tmp_path) -> None:
    with pytest.raises(SystemExit) as exit_info:
        optimize_main(["--t-max", "nan", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.startswith("error: --t-max ") and "t_max" not in err
