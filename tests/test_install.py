"""A non-editable install into a fresh venv finds the robot files (package data)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_non_editable_install_finds_robot_files(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    pip = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", str(REPO)], capture_output=True, text=True)
    assert pip.returncode == 0, pip.stderr[-3000:]
    # Reuse this environment's third-party packages rather than download them again, without its
    # editable cocoa-db: plain path lines in a .pth add directories but run none of their hooks.
    purelib = subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip()
    prefix = Path(sys.prefix).resolve()
    deps = [p for p in sys.path if p and Path(p).is_dir()
            and (Path(p).resolve().is_relative_to(prefix) or not Path(p).resolve().is_relative_to(REPO))]
    (Path(purelib) / "zz_test_deps.pth").write_text("\n".join(deps) + "\n")
    code = (
        "import cocoa_db, cocoa_db.robot as r; from cocoa_db.robot import load_robot;"
        "m = load_robot(); print(cocoa_db.__file__); print(r.DEFAULT_URDF); print(m.nv)"
    )
    run = subprocess.run([str(py), "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout.split()
    assert out[0].startswith(str(venv)), out
    assert out[1].startswith(str(venv)) and out[1].endswith("cocoa.urdf"), out
    assert out[2] == "25"
    cli = subprocess.run([str(venv / "bin" / "cocoa-db"), "robot", "--json"], capture_output=True, text=True, cwd=tmp_path)
    assert cli.returncode == 0, cli.stderr[-3000:]
    assert '"home_collision_free": true' in cli.stdout
