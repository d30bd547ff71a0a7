"""The ``cocoa-db`` command as a whole: the query group and its aliases, every command's
``--help``, the shared options, and a command module that fails to import."""

import json

import click
import pytest
from click.testing import CliRunner

from cocoa_db.cli.main import cli
from cocoa_db.cli.options import executor_args
from cocoa_db.errors import InvalidInput

QUERIES = ("grasp", "base-placement", "navigate", "arm-motion")
ALIASES = {"base-placement": "query base-placement", "navigate": "query navigate"}
# run times vary from call to call; everything else of a seeded plan is the same
TIMING_KEYS = ("planning_time_s", "simplification_time_s", "total_time_s")


def _command_paths(group: click.Group, ctx: click.Context, prefix=()):
    """Every command under ``group`` as a tuple of names, groups first."""
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        yield prefix + (name,)
        if isinstance(cmd, click.Group):
            yield from _command_paths(cmd, click.Context(cmd, parent=ctx, info_name=name), prefix + (name,))


def test_every_command_has_help():
    paths = list(_command_paths(cli, click.Context(cli, info_name="cocoa-db")))
    assert {("query", q) for q in QUERIES} <= set(paths)
    assert {("build", "all"), ("plot", "grasps"), ("scenario", "mobile"), ("robot",), ("demo",)} <= set(paths)
    for path in paths:
        r = CliRunner().invoke(cli, [*path, "--help"])
        assert r.exit_code == 0, (path, r.output)
        assert "Usage:" in r.output and "UNAVAILABLE" not in r.output, path


def test_query_commands_share_the_query_options():
    from cocoa_db.cli.query_cmds import query

    for name in QUERIES:
        names = {p.name for p in query.commands[name].params}
        assert {"urdf", "srdf", "as_json"} <= names, name


def test_builds_share_the_executor_options():
    from cocoa_db.cli.grasp_cmds import build_grasp
    from cocoa_db.cli.reach_cmds import build_all, build_inverse_reachability, build_reachability

    for cmd in (build_reachability, build_inverse_reachability, build_grasp, build_all):
        names = {p.name for p in cmd.params}
        assert {"executor", "workers", "scheduler", "resume", "quiet", "urdf", "srdf"} <= names, cmd.name


def test_aliases_are_listed_as_aliases():
    r = CliRunner().invoke(cli, ["--help"])
    assert r.exit_code == 0
    for name, target in ALIASES.items():
        line = next(ln for ln in r.output.splitlines() if ln.strip().startswith(name + " "))
        assert f"Alias of `cocoa-db {target}`" in line
        r_alias = CliRunner().invoke(cli, [name, "--help"])
        r_query = CliRunner().invoke(cli, [*target.split(), "--help"])
        assert f"Alias of `cocoa-db {target}`" in r_alias.output
        # the same options, in the same order, with the same help
        assert r_alias.output.split("Options:")[1] == r_query.output.split("Options:")[1]


def test_alias_gives_the_same_output_as_the_query_group():
    args = ["--scene", "apartment", "--start", "1.2", "2.2", "0", "--goal", "3.0", "2.0", "1.0", "--seed", "3", "--json"]
    outputs = []
    for command in (["query", "navigate"], ["navigate"]):
        r = CliRunner().invoke(cli, command + args)
        assert r.exit_code == 0, r.output
        d = json.loads(r.output)
        outputs.append({k: v for k, v in d.items() if k not in TIMING_KEYS})
    assert outputs[0] == outputs[1]
    assert outputs[0]["goal"][:2] == [3.0, 2.0]


def test_query_arm_motion_json():
    r = CliRunner().invoke(cli, ["query", "arm-motion", "--scene", "table_mugs", "--goal-pose", "0.95,0.27,0.95,0,0,0,1",
                                 "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["arm"] == "left_arm" and len(d["q_goal"]) == 7 and d["duration_s"] > 0 and d["waypoints"] >= 2
    # the same goal as joint values: a plan that ends there
    goal = ",".join(str(v) for v in d["q_goal"])
    r = CliRunner().invoke(cli, ["query", "arm-motion", "--scene", "table_mugs", "--goal-joints", goal, "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["q_goal"] == pytest.approx(d["q_goal"], abs=1e-4)


@pytest.mark.parametrize("args, words", [
    ([], ["--goal-joints", "--goal-pose"]),
    (["--goal-joints", "0,0", "--goal-pose", "1,0,1,0,0,0,1"], ["one of them"]),
    (["--goal-joints", "0,a"], ["--goal-joints", "numbers"]),
    (["--goal-joints", "0,0,0"], ["goal", "(7,)"]),
    (["--goal-pose", "0.9,0.3,0.9,0,0,0,1", "--planner", "nope"], ["planner", "rrtconnect", "'nope'"]),
])
def test_query_arm_motion_bad_input(args, words):
    r = CliRunner().invoke(cli, ["query", "arm-motion", "--scene", "table_mugs", *args])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error: InvalidInput: ")
    for w in words:
        assert w in r.output


def test_executor_args():
    assert executor_args("processes", None, None, False, False) == {
        "executor": "processes", "workers": None, "scheduler": None, "resume": False, "progress": True}
    assert executor_args("processes", None, "tcp://h:1", True, True) == {
        "executor": "dask", "workers": None, "scheduler": "tcp://h:1", "resume": True, "progress": False}
    with pytest.raises(InvalidInput, match="--workers N or --scheduler"):
        executor_args("dask", 2, "tcp://h:1", False, False)
    with pytest.raises(InvalidInput, match="--executor dask"):
        executor_args("serial", None, "tcp://h:1", False, False)


@pytest.mark.parametrize("target, error", [
    ("cocoa_db.cli.no_such_module:cmd", "ModuleNotFoundError"),
    ("cocoa_db.cli.store_cmds:no_such_command", "AttributeError"),
])
def test_a_command_that_fails_to_import_is_an_error(monkeypatch, target, error):
    monkeypatch.setitem(cli.lazy, "broken", target)
    r = CliRunner().invoke(cli, ["--help"])
    assert r.exit_code == 0, r.output
    line = next(ln for ln in r.output.splitlines() if ln.strip().startswith("broken "))
    assert "UNAVAILABLE" in line and error in line
    assert "info " in r.output                       # the others are still there
    for args in (["broken"], ["broken", "--json", "x"], ["broken", "--help"]):
        r = CliRunner().invoke(cli, args)
        assert r.exit_code == 2, (args, r.output)
        assert r.output.startswith(f"error: {error}: the command 'broken' is unavailable: importing {target} failed")
    r = CliRunner().invoke(cli, ["info", "--help"])
    assert r.exit_code == 0


def test_int_options_are_checked():
    r = CliRunner().invoke(cli, ["plot", "grasps", __file__, "-o", "x.png", "--count", "0"])
    assert r.exit_code == 2 and "Invalid value for '--count': 0 is not in the range 1<=x<=1000" in r.output
