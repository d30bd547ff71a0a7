"""``cocoa-db control-test``."""

from __future__ import annotations

from click.testing import CliRunner

from cocoa_db.cli.control_cmds import control_test


def test_control_test_cable_joint_dual_loop(tmp_path):
    out = tmp_path / "elbow.png"
    r = CliRunner().invoke(control_test, ["--joint", "left_elbow", "--input", "ramp", "--dual-loop", "--transport", "loopback",
                                          "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "dual loop" in r.output and "% of the demand range" in r.output
    assert out.stat().st_size > 10_000


def test_control_test_servo_step_over_the_pty(tmp_path):
    out = tmp_path / "wrist.png"
    r = CliRunner().invoke(control_test, ["--joint", "left_wrist_pitch", "--input", "step", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "left_wrist_pitch (servo" in r.output
    assert out.exists()


def test_control_test_rejects_unknown_joint():
    r = CliRunner().invoke(control_test, ["--joint", "left_knee"])
    assert r.exit_code != 0 and "left_knee" in r.output


def test_registered_in_the_root_cli():
    from cocoa_db.cli.main import cli

    r = CliRunner().invoke(cli, ["control-test", "--help"])
    assert r.exit_code == 0 and "--dual-loop" in r.output
