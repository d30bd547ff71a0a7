"""Every numeric CLI option is range-checked by its click type (issue 18 item 5).

The test walks the command tree of ``cocoa_db.cli.main:cli`` and gives every numeric option of
every command NaN, inf, -1, 0 and a huge value. A value the option refuses ends in click's
``Invalid value for '<option>'`` (exit 2); a legal one is followed by a stray extra argument,
which click refuses only after it has converted every option, so no command runs: each
command's callback is replaced by one that fails the test if it is ever called.
"""

from __future__ import annotations

import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from cocoa_db.cli.main import cli

VALUES = {"nan": "nan", "inf": "inf", "-1": "-1", "0": "0", "huge": "1e300"}
HUGE_INT = str(10**30)
STRAY = "STRAY-EXTRA-ARGUMENT"

#: (option, value) pairs that are legal wherever the option appears: seeds from 0, indices from
#: 0, coordinates (x, y, yaw, heights) of either sign, counts and paddings that may be 0
LEGAL = {
    ("--seed", "0"), ("--free-index", "0"), ("--rotation-level", "0"), ("--robust-samples", "0"),
    ("--box-padding", "0"), ("--damping", "0"), ("--yaw-damping", "0"), ("--port", "0"), ("--viewer-port", "0"),
    ("--threshold", "0"), ("--at", "0"),
    *((opt, v) for opt in ("--start", "--goal", "--base", "--z", "--torso", "--slice-height") for v in ("-1", "0")),
}

#: options whose bad numbers would still be accepted: option -> why (strict xfail); none left
NOT_OWNED: dict = {}


def _is_number(param) -> bool:
    t = param.type
    return isinstance(param, click.Option) and isinstance(t, (click.types.IntParamType, click.types.FloatParamType))


def _commands():
    """``(path, command)`` for every leaf command of the tree."""
    ctx = click.Context(cli)
    out = []

    def walk(cmd, path):
        if isinstance(cmd, click.Group):
            for name in cmd.list_commands(ctx):
                walk(cmd.get_command(ctx, name), path + [name])
        else:
            out.append((path, cmd))

    walk(cli, [])
    return out


COMMANDS = _commands()
NUMERIC = [(path, cmd, p) for path, cmd in COMMANDS for p in cmd.params if _is_number(p)]


def test_the_walk_finds_the_numeric_options():
    found = {(" ".join(path), p.opts[0]) for path, _, p in NUMERIC}
    assert {("build reachability", "--xyz-delta"), ("build grasp", "--workers"), ("query navigate", "--start"),
            ("scenario mugs", "--cycle-time"), ("hic", "--m1"), ("ik-test", "--samples")} <= found
    assert len(found) > 60


@pytest.fixture
def no_work(monkeypatch):
    """Replace every command's callback: reaching one means a command would have run."""
    ran = []
    for path, cmd in COMMANDS:
        monkeypatch.setattr(cmd, "callback", lambda *a, _p=tuple(path), **k: ran.append(_p))
    return ran


def _params():
    out = []
    for path, _, p in NUMERIC:
        key = (" ".join(path), p.opts[0])
        reason = NOT_OWNED.get(key)
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(path, p.name, id=f"{key[0]} {key[1]}", marks=marks))
    return out


@pytest.mark.parametrize("path,param_name", _params())
def test_every_numeric_option_refuses_bad_numbers(path, param_name, no_work):
    cmd = dict((tuple(p), c) for p, c in COMMANDS)[tuple(path)]
    param = next(p for p in cmd.params if p.name == param_name)
    opt = param.opts[0]
    positional = ["BOGUS-ARGUMENT"] * sum(isinstance(p, click.Argument) for p in cmd.params)
    runner = CliRunner()
    for label, value in VALUES.items():
        if label == "huge" and isinstance(param.type, click.types.IntParamType):
            value = HUGE_INT
        args = [*path, opt, *([value] * param.nargs), *positional, STRAY]
        r = runner.invoke(cli, args)
        out = r.output                      # stdout and stderr, as a terminal shows them
        assert r.exception is None or isinstance(r.exception, SystemExit), (args, out, r.exception)
        assert "Traceback" not in out, (args, out)
        assert r.exit_code == 2, (args, r.exit_code, out)
        refused = f"Invalid value for '{opt}'" in out or any(f"Invalid value for '{o}'" in out for o in param.opts)
        if (opt, label) in LEGAL:
            assert not refused, (args, out)
        else:
            assert refused, (f"{' '.join(path)} {opt} {value}: accepted, not refused", out)
    assert no_work == []


def test_workers_above_the_cpu_count_are_capped_with_a_note(no_work, monkeypatch):
    import cocoa_db.jobs as jobs

    monkeypatch.setattr(jobs, "default_workers", lambda: 2)
    r = CliRunner().invoke(cli, ["build", "reachability", "--workers", "64", STRAY])
    assert r.exit_code == 2 and "note: --workers 64 is more than the 2 CPUs here; using 2" in r.stderr
    assert r.stderr.count("note:") == 1
    r = CliRunner().invoke(cli, ["build", "reachability", "--workers", "2", STRAY])
    assert "note:" not in r.stderr
    r = CliRunner().invoke(cli, ["build", "reachability", "--workers", str(10**6), STRAY])
    assert r.exit_code == 2 and "Invalid value for '--workers'" in r.output
    assert no_work == []


def test_the_cap_reaches_the_build(monkeypatch):
    """The capped value is what the command gets."""
    import cocoa_db.jobs as jobs
    from cocoa_db.cli import options

    monkeypatch.setattr(jobs, "default_workers", lambda: 3)
    seen = {}

    @click.command()
    @options.workers_option()
    def probe(workers):
        seen["workers"] = workers

    assert CliRunner().invoke(probe, ["--workers", "50"]).exit_code == 0 and seen["workers"] == 3
    assert CliRunner().invoke(probe, ["--workers", "1"]).exit_code == 0 and seen["workers"] == 1
    assert CliRunner().invoke(probe, []).exit_code == 0 and seen["workers"] is None


def test_a_number_list_refuses_nan_and_inf():
    from cocoa_db.cli.options import number_list
    from cocoa_db.errors import InvalidInput

    assert number_list("--rolls-deg", "0, 90,180") == (0.0, 90.0, 180.0)
    for text in ("0,nan", "inf", "1,-inf"):
        with pytest.raises(InvalidInput, match="--rolls-deg must be finite numbers"):
            number_list("--rolls-deg", text)


def test_subprocess_smoke(tmp_path):
    """The installed command, in its own interpreter: a clean exit 2 and no traceback."""
    r = subprocess.run([sys.executable, "-m", "cocoa_db.cli.main", "build", "reachability", "--xyz-delta", "nan",
                        "--out", str(tmp_path / "db")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Invalid value for '--xyz-delta'" in r.stderr and "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "db").exists()
