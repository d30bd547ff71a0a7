"""Issue 18: a kill at any moment resumes to the same datasets, signals stop a build cleanly,
full disks, read-only folders, devices and a second build give typed errors, progress moves.

The kills run in forked children (no interpreter start-up per kill) that SIGKILL themselves at
exact points of a write (torn segment file, mid-commit) or are killed by this process at random
moments; benchmarks/hardening.py repeats it at 20 random moments and on the CLI.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import weakref

import numpy as np
import pytest

from cocoa_db import jobs, stores
from cocoa_db.errors import DatabaseError
from cocoa_db.stores import hdf5

HEADER = dict(format="cocoa-db/hardening", format_version=1, robot_hash="h", manipulator="arm",
              config={"n": 10}, generator_version="1", rebuild_command="python -c build")
N_CHUNKS = 10


def _work(chunk):
    rng = np.random.default_rng(chunk.seed)
    return {"poses": rng.normal(size=(1000, 8)), "ids": np.full(1000, chunk.id, dtype=np.int32)}


def _build(path, resume=False):
    """The tiny generator: 10 appended chunks, two datasets derived at the end, a commit."""
    chunks = [jobs.Chunk(i, 100 + i, weight=1000) for i in range(N_CHUNKS)]
    w = stores.create(path, resume=resume, **HEADER)

    def merge(c, a):
        w.append("poses", a["poses"], units="m", columns=list("abcdefgh"))
        w.append("ids", a["ids"])
        w.mark_done(c.id)

    with w:
        rep = jobs.run(chunks, _work, merge, executor="serial", skip=w.done_chunks(), progress=False)
        w.write("sorted", np.sort(w.read("poses")[:, 0]), units="m")
        w.write("names", np.array(["a", "é"]))
        w.set_attr("n", N_CHUNKS)
        w.commit()
    return rep


def _datasets(path):
    with stores.open_store(path, format=HEADER["format"]) as s:
        return {n: (s[n].tobytes(), s.dataset_attrs(n)["sha256"]) for n in s.names()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    t0 = time.perf_counter()
    _build(path)
    return _datasets(path), time.perf_counter() - t0


def _fork(fn):
    pid = os.fork()
    if pid == 0:                              # pragma: no cover - the child
        code = 0
        try:
            fn()
        except BaseException:                 # noqa: BLE001 - SIGTERM's Terminated ends the child
            code = 1
        os._exit(code)
    return pid


def _kill_self_on(obj, name, nth, tear=False):
    """Patch ``obj.name`` (in the child) to SIGKILL the process at its ``nth`` call; with ``tear``
    (``os.write``) half the buffer is written first."""
    real = getattr(obj, name)
    calls = [0]

    def patched(*a, **k):
        calls[0] += 1
        if calls[0] == nth:
            if tear:
                real(a[0], bytes(a[1])[: max(1, len(a[1]) // 2)])
            os.kill(os.getpid(), signal.SIGKILL)
        return real(*a, **k)

    setattr(obj, name, patched)


def _tear_segment(nth):
    """In the child: the ``nth`` durable write leaves half its temporary file, then SIGKILL."""
    real = hdf5._write_atomic
    calls = [0]

    def patched(target, parts):
        calls[0] += 1
        if calls[0] == nth:
            data = b"".join(bytes(p) for p in parts)
            target.with_name(f".tmp-{os.getpid()}-{target.name}").write_bytes(data[: len(data) // 2])
            os.kill(os.getpid(), signal.SIGKILL)
        return real(target, parts)

    hdf5._write_atomic = patched


# mid-write of a chunk's segment, of a whole dataset, mid-commit (HDF5 datasets written, checksums
# being computed), just before and just after the commit's rename
KILL_POINTS = [
    ("3rd segment torn", lambda: _tear_segment(3)),
    ("os.write: the 3rd segment's header torn", lambda: _kill_self_on(os, "write", 6 * 2 + 3, tear=True)),
    ("the final phase's first dataset torn", lambda: _tear_segment(N_CHUNKS + 1)),
    ("mid-commit: 2nd HDF5 dataset", lambda: _kill_self_on(hdf5, "_new_dataset", 2)),
    ("mid-commit: checksums", lambda: _kill_self_on(hdf5, "_manifest_entry", 3)),   # each dataset once its sha256 is known
    ("before the commit's rename", lambda: _kill_self_on(os, "replace", N_CHUNKS + 4)),
    ("after the commit's rename", lambda: _kill_self_on(hdf5, "_fsync_dir", N_CHUNKS + 4)),
]


@pytest.mark.parametrize("where,patch", KILL_POINTS, ids=[k[0] for k in KILL_POINTS])
def test_sigkill_at_an_exact_point_resumes_to_the_same_datasets(tmp_path, reference, where, patch):
    path = tmp_path / "k.h5"
    pid = _fork(lambda: (patch(), _build(path)))
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, where
    rep = _build(path, resume=True)
    assert _datasets(path) == reference[0]
    assert not stores.partial_path(path).exists() and not hdf5.segments_dir(path).exists()
    if "3rd segment" in where:
        assert rep.skipped == 2                 # the torn third chunk was redone, the first two kept


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_kills_at_random_moments_resume_to_the_same_datasets(tmp_path, reference, sig):
    rng = np.random.default_rng(18 + sig)
    t_ref = reference[1]
    resumed = 0
    for k in range(3):
        path = tmp_path / f"r{k}.h5"
        pid = _fork(lambda: _build(path))
        time.sleep(float(rng.uniform(0.05, 1.1)) * t_ref)
        os.kill(pid, sig)
        os.waitpid(pid, 0)
        if not path.exists():
            resumed += _build(path, resume=True).skipped > 0
        elif stores.partial_path(path).exists():
            _build(path, resume=True)          # killed between the rename and the clean-up
        assert _datasets(path) == reference[0], (k, sig)
    assert resumed >= 1


def test_a_damaged_segment_is_found_and_its_chunk_redone(tmp_path, reference, capsys):
    path = tmp_path / "d.h5"
    pid = _fork(lambda: (_kill_self_on(hdf5, "_new_dataset", 1), _build(path)))
    os.waitpid(pid, 0)
    seg = sorted(hdf5.segments_dir(path).glob("chunk-*.seg"))[4]
    data = bytearray(seg.read_bytes())
    data[len(data) // 2] ^= 0x5A                 # a bit flip in the compressed rows
    seg.write_bytes(bytes(data))
    rep = _build(path, resume=True)
    assert rep.skipped == N_CHUNKS - 1 and rep.done == 1
    assert "chunk-0000000004.seg" in capsys.readouterr().err
    assert _datasets(path) == reference[0]


def test_a_second_build_of_the_same_store_names_the_holder(tmp_path):
    path = tmp_path / "x.h5"
    r, w_ = os.pipe()
    pid = _fork(lambda: (stores.create(path, **HEADER), os.write(w_, b"1"), time.sleep(30)))
    try:
        assert os.read(r, 1) == b"1"
        with pytest.raises(DatabaseError, match=f"another build \\(PID {pid}\\)"):
            stores.create(path, resume=True, **HEADER)
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    # the kernel dropped the dead holder's lock: the next build goes ahead
    stores.create(path, resume=True, **HEADER).close()


def test_a_signal_python_drops_still_stops_the_run(capfd):
    """A SIGINT whose KeyboardInterrupt lands in a weakref callback (the lost Ctrl-C of the issue)."""

    class Thing:
        pass

    def work(chunk):
        if chunk.id == 1:
            t = Thing()
            weakref.finalize(t, lambda: (os.kill(os.getpid(), signal.SIGINT), time.sleep(0.05)))
            del t                                # the handler's exception is raised in the callback
        return {}

    merged = []
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(jobs.Interrupted) as err:
        jobs.run([jobs.Chunk(i, i) for i in range(4)], work, lambda c, r: merged.append(c.id), executor="serial",
                 progress=False)
    assert err.value.exit_code == 130 and merged == [0]
    assert "Exception ignored" not in capfd.readouterr().err
    assert signal.getsignal(signal.SIGINT) is before          # restored


def test_progress_moves_within_a_single_chunk(capsys, monkeypatch):
    monkeypatch.setenv("COCOA_DB_PROGRESS_INTERVAL", "0")

    def slow(chunk):
        for i in range(0, 1000, 250):
            jobs.report_progress(i)
            time.sleep(0.01)
        return {}

    jobs.run([jobs.Chunk(0, 0, weight=1000)], slow, lambda c, r: None, executor="serial", label="one", unit="poses")
    lines = capsys.readouterr().err.strip().splitlines()
    during = [l for l in lines if l.startswith("one: 0/1 chunks")]
    assert [l.split()[3] for l in during] == ["0/1,000", "0/1,000", "250/1,000", "500/1,000", "750/1,000"]
    assert lines[-1].startswith("one: 1/1 chunks, 1,000/1,000 poses (100%)")


# --- the CLI ------------------------------------------------------------------------------------
COCOA = [sys.executable, "-m", "cocoa_db.cli.main"]


@pytest.mark.parametrize("args,match", [
    (["build", "ik", "--out", "/dev/full"], "--out '/dev/full': /dev/full is a device, not a directory"),
    (["plot", "reachability", "x.h5", "--z", "1", "-o", "/dev/full"], "is a device or special file"),
    (["plot", "grasps", "x.h5", "-o", "fig.docx"], "extension '.docx' is not supported"),
    (["query", "navigate", "--start", "0", "0", "0", "--goal", "1", "0", "0", "-o", "/dev/full"],
     "is a device or special file"),
    (["build", "reachability", "--out", "x.h5/sub"], "x.h5 is not a directory"),
])
def test_bad_outputs_are_refused_before_any_work(args, match, tmp_path, monkeypatch):
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    monkeypatch.chdir(tmp_path)
    (tmp_path / "x.h5").write_bytes(b"")
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2 and match in r.stderr and r.stderr.startswith("error: InvalidInput: "), r.stderr
    assert r.exception is None or isinstance(r.exception, SystemExit)


NS = shutil.which("unshare") and subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode == 0
FULL_DISK = r"""
set -e
mount -t tmpfs -o size=256k tmpfs "$D"
export COCOA_DB_MIN_FREE_BYTES=0
set +e
"$PY" "$DRIVER" "$D/s.h5" 0; echo "rc=$?"
mount -o remount,size=64m tmpfs "$D"
"$PY" "$DRIVER" "$D/s.h5" 1; echo "rc=$?"
mount -o remount,ro tmpfs "$D"
"$PY" -m cocoa_db.cli.main build ik --out "$D/sub"; echo "rc=$?"
"""
DRIVER = r"""
import sys
sys.path.insert(0, {here!r})
from cocoa_db.errors import CocoaError
import test_hardening as t
try:
    rep = t._build(sys.argv[1], resume=sys.argv[2] == "1")
    print("built, resumed", rep.skipped)
except CocoaError as exc:
    print(f"error: {{type(exc).__name__}}: {{exc}}")
    sys.exit(2)
"""


@pytest.mark.skipif(not NS, reason="needs unprivileged user and mount namespaces (unshare -rm) for a small tmpfs")
def test_full_disk_then_resume_and_a_read_only_output(tmp_path, reference):
    d = tmp_path / "small"
    d.mkdir()
    drv = tmp_path / "driver.py"
    drv.write_text(DRIVER.format(here=os.path.dirname(__file__)))
    env = dict(os.environ, D=str(d), PY=sys.executable, DRIVER=str(drv))
    r = subprocess.run(["unshare", "-rm", "sh", "-c", FULL_DISK], capture_output=True, text=True, env=env, timeout=120)
    out = r.stdout.splitlines()
    assert out[0].startswith("error: DatabaseError:") and "disk is full" in out[0] and "--resume" in out[0], r
    assert out[1] == "rc=2"                                  # not 139: no segmentation fault
    assert out[2].startswith("built, resumed ") and int(out[2].split()[-1]) > 0 and out[3] == "rc=0", r
    assert "error: InvalidInput: --out" in r.stderr and "cannot write in" in r.stderr and out[4] == "rc=2", r
    assert "Traceback" not in r.stderr


def test_ctrl_c_while_click_parses_exits_130_not_aborted(monkeypatch):
    """In-process: a KeyboardInterrupt before a command's stop_signals (click's parse, the lazy
    import of the command) ends in the one 'interrupted' line and 130, not click's 'Aborted!' (1)."""
    from click.testing import CliRunner

    from cocoa_db.cli import main

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    for target in ("_leaf_command", "make_context"):
        with monkeypatch.context() as m:
            if target == "_leaf_command":
                m.setattr(main, "_leaf_command", interrupted)
            else:
                m.setattr(main.click.Group, "make_context", interrupted)
            r = CliRunner().invoke(main.cli, ["info", "--help"])
        assert r.exit_code == 130, (target, r.output)
        assert "interrupted (SIGINT)" in r.output and "Aborted" not in r.output, (target, r.output)


def _catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a SIGTERM handler (Python has none by default: ours is installed)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            mask = next(int(ln.split()[1], 16) for ln in f if ln.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(mask & (1 << (signal.SIGTERM - 1)))


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs /proc to see the handler installed")
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_interpreter_start_up_exits_cleanly(sig, code, tmp_path):
    """SIGINT/SIGTERM while `python -m cocoa_db.cli.main` still imports and parses: one line,
    130 / 143, no traceback, no 'Aborted!'. The moments step from the instant cli/main.py has
    installed its handler (seen in /proc; before that Python itself is still importing `site`,
    where no program can catch a signal) through the imports, click and the command."""
    codes = []
    for delay in (0.0, 0.02, 0.08, 0.3):
        p = subprocess.Popen([sys.executable, "-m", "cocoa_db.cli.main", "build", "reachability", "--xyz-delta", "0.2",
                              "--out", str(tmp_path / f"o{delay}"), "--executor", "serial", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
        t0 = time.monotonic()
        while not _catches_sigterm(p.pid) and p.poll() is None and time.monotonic() - t0 < 30:
            time.sleep(0.001)
        time.sleep(delay)
        os.killpg(p.pid, sig)
        _, err = p.communicate(timeout=60)
        codes.append(p.returncode)
        assert p.returncode in (code, 0), (delay, p.returncode, err)
        assert "Traceback" not in err and "Aborted" not in err and "Exception ignored" not in err, (delay, err)
        if p.returncode == code:
            assert err.strip().splitlines()[-1].startswith("interrupted (" + sig.name), (delay, err)
    assert codes.count(code) >= 3, codes     # the build takes seconds: most moments land in it


def test_the_free_space_check_estimates_the_job_from_its_plan(tmp_path, monkeypatch):
    """jobs.run(out=...): before the first result is merged, the folder must hold the whole job:
    that result's bytes per item x the job's items x SPACE_FACTOR, plus MIN_FREE_BYTES."""
    import collections

    chunks = [jobs.Chunk(i, 100 + i, weight=1000) for i in range(N_CHUNKS)]
    per_chunk = 1000 * 8 * 8 + 1000 * 4                   # _work's poses (float64 x 8) and ids (int32)
    need = int(per_chunk * N_CHUNKS * jobs.SPACE_FACTOR)
    assert jobs.space_needed(_work(chunks[0]), 1000, 1000 * N_CHUNKS) == need
    usage = collections.namedtuple("usage", "total used free")
    merged = []
    for free, ok in ((need + hdf5.MIN_FREE_BYTES - 1, False), (need + hdf5.MIN_FREE_BYTES, True)):
        monkeypatch.setattr(hdf5.shutil, "disk_usage", lambda d, free=free: usage(10 * free, 0, free))
        merged.clear()
        if ok:
            jobs.run(chunks, _work, lambda c, a: merged.append(c.id), executor="serial", progress=False, out=tmp_path)
            assert merged == list(range(N_CHUNKS))
        else:
            with pytest.raises(DatabaseError, match=rf"not enough free space .*{need / 2**20:,.1f} MiB estimated"):
                jobs.run(chunks, _work, lambda c, a: merged.append(c.id), executor="serial", progress=False,
                         out=tmp_path)
            assert merged == []                            # refused before anything was merged
    # a resumed job needs room only for what is left
    monkeypatch.setattr(hdf5.shutil, "disk_usage", lambda d: usage(1 << 40, 0, need // 2 + hdf5.MIN_FREE_BYTES))
    jobs.run(chunks, _work, lambda c, a: merged.append(c.id), executor="serial", progress=False, out=tmp_path,
             skip=range(N_CHUNKS // 2))
