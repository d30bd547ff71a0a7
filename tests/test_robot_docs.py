"""docs/robots.md's worked examples run as written: every `$ cocoa-db ...` line, in order, in
a fresh folder, with $ERD = example-robot-data's robots/ folder. A line followed by an
`error: ...` line must fail with that error's class; the others must succeed."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner

from cocoa_db.errors import RobotModelError

DOC = Path(__file__).resolve().parents[1] / "docs" / "robots.md"


def _examples():
    lines = DOC.read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        if line.startswith("$ cocoa-db "):
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            out.append((line[2:], nxt[len("error: "):].split(":")[0] if nxt.startswith("error: ") else None))
    return out


def test_the_doc_has_examples_for_the_three_robots():
    cmds = " ".join(c for c, _ in _examples())
    for urdf in ("ur5_robot.urdf", "panda.urdf", "pr2.urdf"):
        assert urdf in cmds


def test_worked_examples_run_as_written(tmp_path, monkeypatch):
    try:
        from cocoa_db.robot.stock import robots_dir

        erd = robots_dir()
    except RobotModelError as exc:
        pytest.skip(f"example-robot-data is needed: {exc}")
    from cocoa_db.cli.main import cli

    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for cmd, error in _examples():
        args = shlex.split(cmd.replace("$ERD", str(erd)))[1:]
        res = runner.invoke(cli, args, catch_exceptions=False)
        if error is None:
            assert res.exit_code == 0, (cmd, res.output)
        else:
            assert res.exit_code == 2 and re.search(rf"error: {error}:", res.output), (cmd, res.output)
