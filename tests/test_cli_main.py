"""The `dapuzzo` entry point: a run builds the parser of its own subcommand only, with the same options."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dapuzzo_nb.cli import main as M


def _sub(parser, name):
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices[name]


def test_requested_subcommand():
    assert M._requested(["measure", "S", "--step", "1"]) == "measure"
    assert M._requested(["--quiet", "import", "x"]) == "import"  # the module import_ is the command import
    assert M._requested(["--version"]) is None and M._requested([]) is None
    assert M._requested(["measur", "S"]) is None  # a typo gets the whole parser and its usual error


@pytest.mark.parametrize("name", ["measure", "compare", "calibrate", "track", "import", "synth"])
def test_one_subcommand_parser_is_the_same(name):
    full, one = M.build_parser(), M.build_parser(only=name)
    assert _sub(one, name).format_help() == _sub(full, name).format_help()
    assert list(_sub(one, name)._option_string_actions) == list(_sub(full, name)._option_string_actions)


def test_help_lists_every_subcommand_and_a_typo_is_refused():
    r = subprocess.run([sys.executable, "-m", "dapuzzo_nb.cli.main", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and all(c in r.stdout for c in ("measure", "compare", "calibrate", "track", "info"))
    r = subprocess.run([sys.executable, "-m", "dapuzzo_nb.cli.main", "measur", "x"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_measure_process_does_not_import_other_steps():
    code = (
        "import sys; from dapuzzo_nb.cli.main import build_parser; build_parser(only='measure'); "
        "heavy = ('dapuzzo_nb.synth', 'dapuzzo_nb.tracking', 'scipy.optimize', 'vtk'); "
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("env, expected", [(None, "False"), ("1", "True")])
def test_command_line_process_turns_off_numpys_huge_page_advice_unless_the_user_set_it(env, expected):
    # the first large arrays of a fresh process stalled 1.2-2.2 s in the kernel's memory compaction
    import os

    environ = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if env is not None:
        environ["NUMPY_MADVISE_HUGEPAGE"] = env
    code = "import dapuzzo_nb.cli.main, numpy; print(numpy._core.multiarray._get_madvise_hugepage())"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == expected


def test_the_packages_warnings_are_one_line_each_naming_the_command(capsys):
    import warnings

    from dapuzzo_nb.matching.dense import MatchingWarning

    others = []
    with warnings.catch_warnings():  # restores warnings.showwarning
        warnings.simplefilter("always")
        warnings.showwarning = lambda message, category, *a, **k: others.append((category, str(message)))
        M._one_line_warnings("track")
        for _ in range(2):
            warnings.warn(MatchingWarning("seeds: 21 of 36 removed\n by LSM"), stacklevel=1)
        warnings.warn(UserWarning("someone else's"), stacklevel=1)
    err = capsys.readouterr().err
    assert err.count("dapuzzo track: warning: seeds: 21 of 36 removed by LSM\n") == 1
    assert "MatchingWarning" not in err and "warnings.warn" not in err  # no file, line or source text
    assert others == [(UserWarning, "someone else's")]  # other packages' warnings go to Python's own handler
