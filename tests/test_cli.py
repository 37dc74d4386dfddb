import subprocess
import sys

from luseg.cli import build_parser, main
from luseg.errors import LusegError


def test_unknown_provider_is_skipped():
    parser = build_parser(providers=("luseg.no_such_module",))
    assert parser.prog == "luseg"
    assert parser.parse_args([]).command is None


def test_lusegerror_becomes_exit_2(monkeypatch, capsys):
    def boom(args):
        raise LusegError("data/x.png: missing file")

    import luseg.cli as cli

    def fake_build_parser():
        import argparse

        parser = argparse.ArgumentParser(prog="luseg")
        table = cli.Commands(parser)
        table.add("data check", boom, "check")
        return parser

    monkeypatch.setattr(cli, "build_parser", fake_build_parser)
    assert main(["data", "check"]) == 2
    err = capsys.readouterr().err
    assert err == "error: data/x.png: missing file\n"


def test_console_help_runs():
    out = subprocess.run([sys.executable, "-m", "luseg.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "usage: luseg" in out.stdout


def test_one_entry_point_holds_train_and_evaluate():
    # `torchrun -m luseg.cli train|evaluate ...` is the DDP entry point: no per-module main() wrappers.
    parser = build_parser()
    assert (
        parser.parse_args(["train", "--model", "m", "--out", "r"]).handler.__module__ == "luseg.training.cli"
    )
    assert parser.parse_args(["evaluate", "RUN"]).handler.__module__ == "luseg.evaluation.cli"
