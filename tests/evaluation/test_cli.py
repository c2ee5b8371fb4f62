"""`cellctl eval` flags: the issue's exact flags parse; bad values are refused with words."""

from __future__ import annotations

import argparse

import pytest

from cellctl.evaluation import cli


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="cellctl eval")
    cli.configure(parser)
    return parser.parse_args(argv)


def test_the_issues_command_line_parses() -> None:
    args = _parse(["--food", "coffee", "--food", "rice", "--sizes", "50,100,200,500,1000",
                   "--methods", "random,baseline,ee,ee-oof,rnd,oracle,oracle-u",
                   "--attempts", "50", "--seeds", "3", "--json", "out.json"])
    assert args.food == ["coffee", "rice"]
    assert args.sizes == [50, 100, 200, 500, 1000]
    assert args.methods[-1] == "oracle-u"
    assert (args.attempts, args.seeds, str(args.json)) == (50, 3, "out.json")
    assert "--sizes 50,100,200,500,1000" in cli.command_line(args)


@pytest.mark.parametrize("argv", [["--food", "coffee", "--methods", "ee,magic"],
                                  ["--food", "coffee", "--sizes", "50,-1"],
                                  ["--food", "coffee", "--sizes", "fifty"],
                                  []])
def test_bad_flags_are_refused(argv: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2


def test_an_impossible_configuration_is_refused_not_crashed(capsys) -> None:
    args = _parse(["--food", "coffee", "--sizes", "2000", "--no-progress"])
    assert cli.run(args) == 2


def test_subsets_flag_reaches_the_config() -> None:
    from cellctl.evaluation.harness import EvalConfig

    args = _parse(["--food", "coffee", "--subsets", "random"])
    assert args.subsets == "random" and "--subsets random" in cli.command_line(args)
    with pytest.raises(ValueError, match="subsets"):
        EvalConfig(foods=["coffee"], subsets="sometimes")
