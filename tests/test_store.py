"""cocoa_db.stores (the HDF5 machinery): attributes, partial builds and resume, integrity and staleness errors."""

from __future__ import annotations

import json
import os
import shutil
import stat
import time

import h5py
import numpy as np
import pytest

from cocoa_db import stores
from cocoa_db.errors import CorruptDatabase, DatabaseError, InvalidInput, StaleDatabase

HEADER = dict(format="cocoa-db/test", format_version=3, robot_hash="abc123", manipulator="left_arm",
              config={"xyz_delta": 0.04, "level": 0, "names": ("a", "b")}, generator_version="7",
              rebuild_command="cocoa-db build test --manipulator left_arm --out DIR")


def _build(path, rng_seed=0):
    rng = np.random.default_rng(rng_seed)
    w = stores.create(path, **HEADER)
    for chunk in range(3):
        w.append("stats", rng.random((50 + chunk, 8)), units=["m"] * 3 + ["1"] * 5,
                 columns=["x", "y", "z", "qx", "qy", "qz", "qw", "count"])
        w.append("ids", np.arange(10, dtype=np.int32) + 10 * chunk)
        w.mark_done(chunk)
    w.write("grid/reachability", rng.random((12, 12, 12)), units="1")
    w.write("grid/delta", np.float64(0.04), units="m")
    w.write("small", np.arange(6.0).reshape(2, 3), units="m", columns=["a", "b", "c"])
    w.write("names", np.array(["left_arm", "ré"]))
    w.set_attr("origin", np.array([1.0, 2.0, 3.0]))
    w.set_attr("note", {"k": [1, 2]})
    return w.commit()


@pytest.fixture()
def built(tmp_path):
    return _build(tmp_path / "test.h5")


def test_round_trip_attributes_and_datasets(built):
    with stores.open_store(built, format="cocoa-db/test", format_version=3, robot_hash="abc123") as s:
        for k in stores.ROOT_ATTRS:
            assert k in s.attrs
        assert s.format == "cocoa-db/test" and s.format_version == 3 and s.robot_hash == "abc123"
        assert s.manipulator == "left_arm" and s.attrs["generator_version"] == "7"
        assert s.config == {"xyz_delta": 0.04, "level": 0, "names": ["a", "b"]}
        assert s.attrs["origin"] == [1.0, 2.0, 3.0] and s.attrs["note"] == {"k": [1, 2]}
        assert "T" in s.attrs["created"]
        assert sorted(s.names()) == ["grid/delta", "grid/reachability", "ids", "names", "small", "stats"]
        assert s["stats"].shape == (153, 8)
        np.testing.assert_array_equal(s["ids"], np.arange(30, dtype=np.int32))
        assert s["ids"].dtype == np.int32
        assert s["grid/delta"].shape == () and s["grid/delta"] == 0.04
        assert list(s["names"]) == ["left_arm", "ré"]
        a = s.dataset_attrs("stats")
        assert a["columns"] == ["x", "y", "z", "qx", "qy", "qz", "qw", "count"]
        assert a["units"] == ["m"] * 3 + ["1"] * 5
        assert s.dataset_attrs("small")["units"] == "m" and s.dataset_attrs("small")["columns"] == ["a", "b", "c"]
        assert a["sha256"] == stores.array_checksum(s["stats"])
    # the raw file carries the attributes any HDF5 tool can read
    with h5py.File(built, "r") as f:
        assert f.attrs["format"] == "cocoa-db/test" and int(f.attrs["format_version"]) == 3
        assert json.loads(f.attrs["config"])["xyz_delta"] == 0.04
        ds = f["stats"]
        assert ds.compression == "gzip" and ds.chunks is not None and ds.fletcher32
        assert f["grid/reachability"].compression == "gzip"
        assert [str(c) for c in ds.attrs["columns"]][-1] == "count"
        assert "_partial" not in f


def test_same_content_same_checksums(tmp_path):
    a = _build(tmp_path / "a.h5")
    b = _build(tmp_path / "b.h5")
    ia, ib = stores.info(a), stores.info(b)
    assert {k: v["sha256"] for k, v in ia["datasets"].items()} == {k: v["sha256"] for k, v in ib["datasets"].items()}
    c = _build(tmp_path / "c.h5", rng_seed=1)
    assert stores.info(c)["datasets"]["stats"]["sha256"] != ia["datasets"]["stats"]["sha256"]


def test_partial_until_commit_and_reader_never_sees_it(tmp_path):
    path = tmp_path / "p.h5"
    w = stores.create(path, **HEADER)
    w.append("x", np.zeros((3, 2)))
    w.mark_done(0)
    assert stores.partial_path(path).exists() and not path.exists()
    with pytest.raises(DatabaseError, match="--resume"):
        stores.open_store(path)
    w.commit()
    assert path.exists() and not stores.partial_path(path).exists()
    assert stores.open_store(path)["x"].shape == (3, 2)


def test_resume_keeps_done_chunks_and_drops_unfinished_rows(tmp_path):
    path = tmp_path / "r.h5"
    w = stores.create(path, **HEADER)
    w.append("x", np.ones((4, 2)))
    w.mark_done(5)
    w.append("x", np.full((3, 2), 2.0))     # chunk 6 appended but never marked done
    w.append("y", np.ones(2))               # a dataset first seen in the unfinished chunk
    w.close()
    w = stores.create(path, resume=True, **HEADER)
    assert w.resumed and w.done_chunks() == {5}
    assert w.read("x").shape == (4, 2) and "y" not in w.names()
    w.append("x", np.full((3, 2), 3.0))
    w.mark_done(6)
    assert w.done_chunks() == {5, 6}
    w.commit()
    x = stores.open_store(path)["x"]
    np.testing.assert_array_equal(x, np.vstack([np.ones((4, 2)), np.full((3, 2), 3.0)]))


def test_resume_refuses_a_partial_of_another_config(tmp_path):
    path = tmp_path / "r.h5"
    w = stores.create(path, **HEADER)
    w.mark_done(0)
    w.close()
    other = dict(HEADER, config={"xyz_delta": 0.08})
    with pytest.raises(StaleDatabase, match="config"):
        stores.create(path, resume=True, **other)
    # without resume the partial is replaced
    w = stores.create(path, resume=False, **other)
    assert not w.resumed and w.done_chunks() == set()
    w.close()


def test_resume_of_a_damaged_partial_starts_over(tmp_path, capsys):
    path = tmp_path / "r.h5"
    stores.partial_path(path).write_bytes(b"not an hdf5 file at all")
    w = stores.create(path, resume=True, **HEADER)
    assert not w.resumed and w.done_chunks() == set()
    w.close()
    assert "starting the build over" in capsys.readouterr().err


def test_truncated_file_is_corrupt(built, tmp_path):
    data = built.read_bytes()
    for n in (len(data) // 2, len(data) - 100, 200):
        bad = tmp_path / f"trunc{n}.h5"
        bad.write_bytes(data[:n])
        with pytest.raises(CorruptDatabase) as err:
            stores.open_store(bad, format="cocoa-db/test", format_version=3, robot_hash="abc123")
        assert str(bad) in str(err.value)


def _flip(path, offset):
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0x5A]))


def _dataset_offset(path, name, middle=True):
    with h5py.File(path, "r", locking=False) as f:   # the same process may hold it open (locking=False)
        ds = f[name]
        if ds.chunks:
            info = ds.id.get_chunk_info(0)
            return info.byte_offset + (info.size // 2 if middle else 0)
        return ds.id.get_offset() + (ds.id.get_storage_size() // 2 if middle else 0)


@pytest.mark.parametrize("name", ["stats", "grid/reachability", "small", "ids"])
def test_flipped_byte_inside_a_dataset_is_detected(built, name):
    _flip(built, _dataset_offset(built, name))
    with pytest.raises(CorruptDatabase, match="damaged"):
        stores.open_store(built, format="cocoa-db/test", format_version=3, robot_hash="abc123")
    with pytest.raises(CorruptDatabase):
        stores.verify(built)
    # opened without the up-front check, reading that dataset still refuses
    s = stores.open_store(built, verify=False)
    with pytest.raises(CorruptDatabase, match=name):
        s[name]
    s.close()


def test_every_single_byte_flip_in_the_data_region_is_caught(built):
    """Flip each of 40 bytes spread over the raw data of a contiguous and a chunked dataset."""
    clean = built.read_bytes()
    for name in ("small", "stats"):
        start = _dataset_offset(built, name, middle=False)
        with h5py.File(built, "r") as f:
            size = f[name].id.get_chunk_info(0).size if f[name].chunks else f[name].id.get_storage_size()
        for off in np.linspace(start, start + size - 1, 20).astype(int):
            built.write_bytes(clean)
            _flip(built, int(off))
            with pytest.raises(CorruptDatabase):
                with stores.open_store(built) as s:
                    s[name]


def test_modified_attribute_is_detected(built):
    with h5py.File(built, "r+") as f:
        f.attrs["config"] = json.dumps({"xyz_delta": 0.05, "level": 0, "names": ["a", "b"]})
    with pytest.raises(CorruptDatabase, match="checksum"):
        stores.open_store(built)


def test_missing_root_attribute_is_corrupt(built):
    with h5py.File(built, "r+") as f:
        del f.attrs["robot_hash"]
    with pytest.raises(CorruptDatabase, match="robot_hash"):
        stores.open_store(built)


@pytest.mark.parametrize("kw,match", [
    (dict(format_version=4), "format version 3"),
    (dict(robot_hash="ffff"), "another robot model"),
    (dict(format="cocoa-db/ik"), "expected 'cocoa-db/ik'"),
])
def test_stale_store_names_the_rebuild_command(built, kw, match):
    with pytest.raises(StaleDatabase, match=match) as err:
        stores.open_store(built, **{**dict(format="cocoa-db/test", format_version=3, robot_hash="abc123"), **kw})
    assert "rebuild with: cocoa-db build test --manipulator left_arm --out DIR" in str(err.value)
    with pytest.raises(StaleDatabase, match="rebuild with: my command"):
        stores.open_store(built, rebuild_command="my command", **kw)


def test_opened_read_only(built):
    os.chmod(built, stat.S_IRUSR)
    try:
        with stores.open_store(built) as s:
            assert s._f.mode == "r"
            with pytest.raises((OSError, ValueError, KeyError)):
                s._f.create_dataset("new", data=[1])
            assert s["small"].shape == (2, 3)
    finally:
        os.chmod(built, stat.S_IRUSR | stat.S_IWUSR)


def test_delete_scratch_and_compact(tmp_path):
    path = tmp_path / "d.h5"
    w = stores.create(path, **HEADER)
    w.append("scratch", np.random.default_rng(0).random((20000, 8)))
    w.mark_done(0)
    w.write("keep", np.arange(5))
    w.delete("scratch")
    w.commit()
    with stores.open_store(path) as s:
        assert s.names() == ["keep"]
    assert os.path.getsize(path) < 100_000


def test_a_kill_after_delete_still_resumes_with_the_data(tmp_path):
    path = tmp_path / "d.h5"
    w = stores.create(path, **HEADER)
    w.append("scratch", np.arange(10.0))
    w.mark_done(0)
    w.write("final", np.ones(3))
    w.delete("scratch")
    assert w.names() == ["final"]
    with pytest.raises(InvalidInput):
        w.read("scratch")
    w.close()                                     # killed before commit
    w = stores.create(path, resume=True, **HEADER)
    assert w.done_chunks() == {0}
    np.testing.assert_array_equal(w.read("scratch"), np.arange(10.0))
    w.delete("scratch")
    w.commit()
    assert not stores.partial_path(path).exists()
    with stores.open_store(path) as s:
        assert s.names() == ["final"]


def test_info_and_verify(built):
    i = stores.info(built)
    assert i["format"] == "cocoa-db/test" and i["datasets"]["stats"]["shape"] == [153, 8]
    assert i["datasets"]["stats"]["units"][0] == "m" and i["file_bytes"] > 0
    v = stores.verify(built, format="cocoa-db/test")
    assert v["datasets"] == 6 and v["bytes_checked"] > 153 * 8 * 8


def test_bad_input(tmp_path):
    path = tmp_path / "bad.h5"
    with pytest.raises(InvalidInput, match="format_version"):
        stores.create(path, **dict(HEADER, format_version="1"))
    with pytest.raises(InvalidInput, match="config"):
        stores.create(path, **dict(HEADER, config={"f": object()}))
    with pytest.raises(InvalidInput, match="does not exist"):
        stores.create(tmp_path / "no" / "x.h5", **HEADER)
    w = stores.create(path, **HEADER)
    with pytest.raises(InvalidInput, match="dtype"):
        w.write("obj", np.array([{}, None], dtype=object))
    with pytest.raises(InvalidInput, match="column"):
        w.write("cols", np.zeros((3, 2)), columns=["a", "b", "c"])
    with pytest.raises(InvalidInput, match="reserved"):
        w.write("_partial/x", np.zeros(2))
    with pytest.raises(InvalidInput, match="name"):
        w.write("/abs", np.zeros(2))
    w.append("rows", np.zeros((2, 3)))
    with pytest.raises(InvalidInput, match="do not match"):
        w.append("rows", np.zeros((2, 4)))
    with pytest.raises(InvalidInput, match="appended"):
        w.write("rows", np.zeros((2, 3)))
    with pytest.raises(InvalidInput, match="chunk_id"):
        w.mark_done("3")
    with pytest.raises(InvalidInput, match="reserved"):
        w.set_attr("format", "x")
    w.close()
    with pytest.raises(DatabaseError, match="does not exist"):
        stores.open_store(tmp_path / "missing.h5")


def test_rows_read_on_demand(built):
    """Store.rows: the rows asked for, paired with columns, the same as the whole read; the rows
    read are kept; a flipped byte in a chunk it reads raises CorruptDatabase (Fletcher-32)."""
    with stores.open_store(built, verify=False) as s:
        whole = s["stats"]
        r = s.rows("stats")
        assert len(r) == len(whole) and r.shape == whole.shape
        rows = np.array([5, 0, 152, 5, 77])
        cols = np.array([0, 7, 3, 3, 1])
        np.testing.assert_array_equal(r[rows, cols], whole[rows, cols])
        np.testing.assert_array_equal(r[rows], whole[rows])
        assert r._have.sum() == 4
        with pytest.raises(InvalidInput, match="nope"):
            s.rows("nope")
    _flip(built, _dataset_offset(built, "stats"))
    with stores.open_store(built, verify=False) as s:
        with pytest.raises(CorruptDatabase, match="stats"):
            s.rows("stats")[np.arange(153)]


# ----- the open memo and the root manifest (issue 20: a query's first call) ------------------
def _spy_headers(monkeypatch):
    """Count the full header checks (the memo skips them)."""
    from cocoa_db.stores import hdf5

    calls = []
    real = hdf5._check_header
    monkeypatch.setattr(hdf5, "_check_header", lambda path, f: (calls.append(path), real(path, f))[1])
    return calls


def _settle():
    time.sleep(0.05)   # past the file system's timestamp granule (a jiffy), as STABLE_NS would be


def test_open_memo_skips_an_unchanged_file_and_sees_in_place_writes_and_rebuilds(tmp_path, monkeypatch):
    from cocoa_db.stores import hdf5

    hdf5.forget_checked()
    path = _build(tmp_path / "m.h5")
    assert hdf5.file_identity(path) is None              # just written: not trusted for 2 s
    monkeypatch.setattr(hdf5, "STABLE_NS", 20_000_000)   # 20 ms instead: the test waits _settle()
    _settle()
    calls = _spy_headers(monkeypatch)
    with stores.open_store(path) as s:                   # the first open checks everything
        small = s["small"]
    with stores.open_store(path) as s:                   # the second reads nothing of the header
        np.testing.assert_array_equal(s["small"], small)
        assert s.attrs["config"]["xyz_delta"] == 0.04
        s.attrs["config"]["xyz_delta"] = 9.0             # a caller's edit does not reach the memo
    with stores.open_store(path) as s:
        assert s.attrs["config"]["xyz_delta"] == 0.04
    assert len(calls) == 1
    # a byte flipped in place after a clean open: new mtime and ctime, the next open checks again
    _settle()
    _flip(path, _dataset_offset(path, "small"))
    _settle()                                             # the memo's key sees it, not the 2 s bypass
    with pytest.raises(CorruptDatabase, match="small.*rebuild it with: cocoa-db build test"):
        stores.open_store(path)
    with stores.open_store(path, verify=False) as s, pytest.raises(CorruptDatabase, match="small"):
        s["small"]
    assert len(calls) >= 2                                # the new version's header was checked again
    # ... also with the modification time put back (ctime cannot be)
    clean = _build(tmp_path / "clean.h5")
    _settle()
    with stores.open_store(clean) as s:
        s["small"]
    st = os.stat(clean)
    _settle()
    _flip(clean, _dataset_offset(clean, "small"))
    os.utime(clean, ns=(st.st_atime_ns, st.st_mtime_ns))
    _settle()
    with pytest.raises(CorruptDatabase, match="small"):
        stores.open_store(clean)
    # a rebuild (another file renamed onto the path) is seen
    first = _build(tmp_path / "first.h5")
    _settle()
    with stores.open_store(first) as s:
        stats_0 = s["stats"]
    other = _build(tmp_path / "other.h5", rng_seed=1)
    with h5py.File(other, "r") as f:
        stats_1 = f["stats"][()]
    assert not np.array_equal(stats_0, stats_1)
    os.replace(other, first)
    _settle()
    with stores.open_store(first) as s:
        np.testing.assert_array_equal(s["stats"], stats_1)
    # cocoa-db verify always reads the file again
    _settle()
    n = len(calls)
    stores.verify(first)
    stores.verify(first)
    assert len(calls) == n + 2


def test_store_without_a_root_manifest_reads_the_datasets_attributes(built):
    """Stores written before the root manifest: opened, read and checked as before."""
    from cocoa_db.stores import hdf5

    with h5py.File(built, "r+") as f:                    # the layout of a pre-issue-20 build
        del f.attrs["manifest"], f.attrs[hdf5.PACKED_ROOT]
        names = json.loads(f.attrs["datasets"])
        manifest = {n: hdf5._stored_manifest_entry(f[n]) for n in names}
        root = {k: v for k, v in hdf5._decode_root(f.attrs).items() if k != "checksum"}
        f.attrs["checksum"] = hdf5._root_checksum(root, manifest)
    with stores.open_store(built, format="cocoa-db/test", format_version=3) as s:
        assert s.dataset_attrs("small")["columns"] == ["a", "b", "c"] and s["small"].shape == (2, 3)
        assert "manifest" not in s.attrs
    assert stores.verify(built)["datasets"] == 6
    with h5py.File(built, "r+") as f:
        f["small"].attrs["units"] = "mm"
    with pytest.raises(CorruptDatabase, match="checksum"):
        stores.open_store(built)


def test_root_manifest_covers_every_dataset(built):
    """A store with the root manifest: the open reads no dataset attribute; a dataset removed or
    an attribute changed is refused when the dataset is used, and by verify; the manifest itself
    is under the store checksum."""
    with h5py.File(built, "r") as f:
        man = json.loads(f.attrs["manifest"])
        assert sorted(man) == json.loads(f.attrs["datasets"]) and man["small"]["columns"] == ["a", "b", "c"]
    with h5py.File(built, "r+") as f:
        del f["small"]
        f["grid/delta"].attrs["units"] = "mm"
    with stores.open_store(built, verify=False) as s:
        assert s["stats"].shape == (153, 8)              # the others still read
        with pytest.raises(CorruptDatabase, match="'small' is missing; rebuild with: cocoa-db build test"):
            s["small"]
    with pytest.raises(CorruptDatabase, match="'grid/delta' does not match the store's manifest"):
        stores.open_store(built)                          # verify=True checks every dataset, attributes too
    with pytest.raises(CorruptDatabase):
        stores.verify(built)
    with pytest.raises(CorruptDatabase, match="small"):
        stores.info(built)
    from cocoa_db.stores import hdf5

    with h5py.File(built, "r+") as f:                    # the manifest as an open reads it: in the packed attribute
        p = json.loads(f.attrs[hdf5.PACKED_ROOT])
        m = json.loads(p["manifest"])
        m["stats"]["units"] = ["mm"] * 8
        p["manifest"] = f.attrs["manifest"] = json.dumps(m)
        f.attrs[hdf5.PACKED_ROOT] = hdf5._canonical_json(p)
    with pytest.raises(CorruptDatabase, match="checksum"):
        stores.open_store(built, verify=False)


def test_planners_of_one_robot_share_opened_stores_and_see_rebuilds(robot, knife_db, tmp_path, monkeypatch):
    """What depends on the robot and a store file only is opened once for all the robot's
    Planners; a rebuilt store (renamed onto the path) and one damaged in place after a clean
    open are seen by the next Planner."""
    import shutil

    from cocoa_db.query import Planner
    from cocoa_db.stores import hdf5

    monkeypatch.setattr(hdf5, "STABLE_NS", 20_000_000)
    db = tmp_path / "db"
    db.mkdir()
    name = "grasp.left_gripper.knife.h5"
    for n in (name, "reachability.left_arm.h5"):
        shutil.copy2(knife_db / n, db / n)
    _settle()
    p1, p2 = Planner(robot, db, "apartment"), Planner(robot, db, "apartment")
    arm = robot.manipulator("left_arm")
    t1 = p1.grasp_table("left_arm", "knife")
    assert p2.grasp_table("left_arm", "knife") is t1 and len(t1.Ts_object_gripper) > 0
    assert p2.ik_solver("left_arm") is p1.ik_solver("left_arm")
    assert p2._reachability_map(arm) is p1._reachability_map(arm) is not None
    assert p2._robot_checker() is p1._robot_checker()
    assert Planner(robot, db, "shelf").grasp_table("left_arm", "knife") is t1   # the scene does not matter
    # a rebuild: the next Planner opens the new file
    shutil.copy2(knife_db / name, db / "next.h5")
    os.replace(db / "next.h5", db / name)
    _settle()
    t3 = Planner(robot, db, "apartment").grasp_table("left_arm", "knife")
    assert t3 is not t1 and os.fstat(t3._store._f.id.get_vfd_handle()).st_ino == os.stat(db / name).st_ino
    np.testing.assert_array_equal(t3.Ts_object_gripper, t1.Ts_object_gripper)
    # damaged in place after that clean open (in what a query reads: format 2's query table):
    # the next Planner refuses it, naming the rebuild
    _flip(db / name, _dataset_offset(db / name, stores.grasp.QUERY_TABLE))
    _settle()
    p4 = Planner(robot, db, "apartment")
    with pytest.raises(CorruptDatabase, match="query_table.*rebuild"):
        p4.grasps("knife")
    assert p1.grasp_table("left_arm", "knife") is t1     # a Planner keeps what it opened


def test_root_read_through_the_low_level_calls_is_the_attribute_read(built):
    """An open reads the root attributes through h5py's low-level calls (issue 20: a cheaper
    first open): the same names, values and types as through ``f.attrs``."""
    from cocoa_db.stores import hdf5

    with h5py.File(built, "r") as f:
        a, b = hdf5._decode_root(f.attrs), hdf5._read_root(f)
    assert a == b and [type(v) for v in a.values()] == [type(v) for v in b.values()] and "manifest" in b


def test_first_read_through_the_low_level_calls_checks_the_layout(built, tmp_path):
    """A dataset's first read goes through h5py's low-level calls (issue 20): the values and
    dtypes of the h5py read, strings and scalars included; a dataset rewritten in place with
    another shape or dtype is refused at that read, one whose values changed by its checksum."""
    with h5py.File(built, "r") as f:
        want = {k: f[k][()] for k in ("stats", "ids", "grid/delta", "grid/reachability", "small")}
    with stores.open_store(built, verify=False) as s:
        for k, v in want.items():
            got = s[k]
            assert got.dtype == v.dtype and got.shape == v.shape
            np.testing.assert_array_equal(got, v)
        assert list(s["names"]) == ["left_arm", "ré"]
    for name, value, match in (("small", np.zeros((3, 2)), "'small' does not match the store's manifest"),
                               ("ids", np.arange(30, dtype=np.int64), "'ids' does not match the store's manifest"),
                               ("small", np.ones((2, 3)), "'small' fails its checksum")):
        path = _build(tmp_path / f"{name}_{value.dtype}_{value.shape}.h5")
        with h5py.File(path, "r+") as f:
            attrs = dict(f[name].attrs)
            del f[name]
            f[name] = value
            f[name].attrs.update(attrs)
        with stores.open_store(path, verify=False) as s:
            assert s["stats"].shape == (153, 8)
            with pytest.raises(CorruptDatabase, match=match):
                s[name]
    path = tmp_path / "empty.h5"
    w = stores.create(path, **HEADER)
    w.write("none", np.zeros((0, 4)), units="m")
    w.commit()
    with stores.open_store(path, verify=False) as s:
        assert s["none"].shape == (0, 4) and s["none"].dtype == np.float64


def test_open_reads_the_packed_root_attributes(built, tmp_path, monkeypatch):
    """A store holds its root attributes twice (issue 20): one by one, for HDF5 tools and older
    readers (whose store checksum over every root attribute still matches), and packed in one
    canonical JSON attribute with the checksum, what an open reads (2 attribute reads, not 12).
    A store without the packed one is read as before, to the same attrs."""
    from cocoa_db.stores import hdf5

    with h5py.File(built, "r") as f:
        separate = hdf5._decode_root(f.attrs)
        packed = json.loads(f.attrs[hdf5.PACKED_ROOT])
        manifest = json.loads(f.attrs["manifest"])
    assert packed == {k: v for k, v in separate.items() if k not in ("checksum", hdf5.PACKED_ROOT)}
    assert hdf5._root_checksum({k: v for k, v in separate.items() if k != "checksum"}, manifest) == separate["checksum"]
    old = tmp_path / "old.h5"
    shutil.copy(built, old)
    with h5py.File(old, "r+") as f:                     # a store written before the packed attribute
        del f.attrs[hdf5.PACKED_ROOT]
        root = {k: v for k, v in hdf5._decode_root(f.attrs).items() if k != "checksum"}
        f.attrs["checksum"] = hdf5._root_checksum(root, manifest)
    with stores.open_store(old) as s:
        old_attrs = {k: v for k, v in s.attrs.items() if k != "checksum"}
    with monkeypatch.context() as m:
        m.setattr(hdf5, "_read_root", lambda f: pytest.fail("the open read the root attributes one by one"))
        with stores.open_store(built, format="cocoa-db/test", format_version=3, robot_hash="abc123", verify=False) as s:
            assert {k: v for k, v in s.attrs.items() if k != "checksum"} == old_attrs
            assert s.attrs["checksum"] == separate["checksum"] and hdf5.PACKED_ROOT not in s.attrs
            assert s.config == {"xyz_delta": 0.04, "level": 0, "names": ["a", "b"]} and s.attrs["note"] == {"k": [1, 2]}
            np.testing.assert_array_equal(s["small"], np.arange(6.0).reshape(2, 3))
    assert stores.verify(built)["datasets"] == stores.verify(old)["datasets"] == 6


def test_in_place_edits_of_the_packed_and_the_separate_root_attributes(built, tmp_path):
    """What an open reads (the packed root attributes) edited in place: refused by a plain open
    (the store checksum covers its text). One of the separate attributes edited, removed or
    added: a plain open returns the packed values, verify (and an open with verify) refuses."""
    from cocoa_db.stores import hdf5

    def copy(name):
        p = tmp_path / name
        shutil.copy(built, p)
        return p

    edited = copy("edited.h5")
    with h5py.File(edited, "r+") as f:
        p = json.loads(f.attrs[hdf5.PACKED_ROOT])
        p["robot_hash"] = "ffff"
        f.attrs[hdf5.PACKED_ROOT] = hdf5._canonical_json(p)
    with pytest.raises(CorruptDatabase, match="checksum"):
        stores.open_store(edited, verify=False)
    with h5py.File(edited, "r+") as f:
        f.attrs[hdf5.PACKED_ROOT] = "[1, 2]"
    with pytest.raises(CorruptDatabase, match="root_attrs is not a JSON object"):
        stores.open_store(edited, verify=False)
    for name, edit, match in (("changed.h5", lambda a: a.__setitem__("robot_hash", "ffff"), "'robot_hash' differs"),
                              ("removed.h5", lambda a: a.__delitem__("config"), "'config' is missing"),
                              ("added.h5", lambda a: a.__setitem__("extra", "x"), "'extra' differs")):
        path = copy(name)
        with h5py.File(path, "r+") as f:
            edit(f.attrs)
        with stores.open_store(path, verify=False) as s:
            assert s.robot_hash == "abc123" and s.config["xyz_delta"] == 0.04
        with pytest.raises(CorruptDatabase, match=match + ".*modified or damaged; rebuild with: cocoa-db build test"):
            stores.verify(path)
        with pytest.raises(CorruptDatabase, match=match):
            stores.open_store(path)


def test_first_read_of_a_contiguous_dataset_is_one_pread(built, monkeypatch):
    """An uncompressed contiguous dataset's first read is one os.preadv of its bytes (issue 20),
    the values HDF5 reads; a chunked (compressed) one is read through HDF5; a byte flipped in
    the bytes read is refused by the dataset's checksum."""
    from cocoa_db.stores import hdf5

    with h5py.File(built, "r") as f:
        want = {k: f[k][()] for k in ("small", "stats", "ids")}
        assert f["small"].chunks is None and f["stats"].chunks is not None
    took = {}
    real = hdf5._pread_contiguous
    monkeypatch.setattr(hdf5, "_pread_contiguous", lambda f, ds, arr: took.setdefault(arr.shape, real(f, ds, arr)))
    with stores.open_store(built, verify=False) as s:
        for k, v in want.items():
            got = s[k]
            assert got.dtype == v.dtype and got.shape == v.shape
            np.testing.assert_array_equal(got, v)
    assert took == {(2, 3): True, (153, 8): False, (30,): False}
    _flip(built, _dataset_offset(built, "small"))
    with stores.open_store(built, verify=False) as s, pytest.raises(CorruptDatabase, match="'small' fails its checksum"):
        s["small"]
