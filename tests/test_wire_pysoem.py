"""An unmodified SOEM master (pysoem), written from pysoem's documentation and nothing of this
project's code, brings the emulated segment to OP over a veth pair in a private namespace."""

from __future__ import annotations

import struct

import pytest

from cocoa_db.fieldbus.wire import emulated_wire, netns_unavailable

pysoem = pytest.importorskip("pysoem")

REASON = netns_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=f"wire tests need a private network namespace: {REASON}")

CYCLES = 10_000
#: how long a cycle waits for its frame [us]: generous, the machine is shared; this asserts the
#: protocol (every frame back with the expected working counter), benchmarks/fieldbus.py the timing
RECEIVE_TIMEOUT = 500_000


def _open(ns):
    from cocoa_db.fieldbus.wire import in_netns

    master = pysoem.Master()
    with in_netns(ns.name):  # the master's raw socket lives in the test's namespace
        master.open(ns.master_iface)
    return master


def _to_op(master, expected_size, timeout_us=2_000_000):
    """pysoem's documented sequence: config_map, SAFE-OP check, outputs, OP request and check.
    SOEM reads the slaves' mappings in parallel threads; on a loaded host an answer later than
    its 2 ms frame timeout leaves a hole, so a short map is mapped again from PRE-OP."""
    for _ in range(3):
        size = master.config_map()
        if size == expected_size:
            break
        master.state = pysoem.PREOP_STATE
        master.write_state()
        master.state_check(pysoem.PREOP_STATE, timeout_us)
    assert size == expected_size, [(len(s.output), len(s.input)) for s in master.slaves]
    assert master.state_check(pysoem.SAFEOP_STATE, timeout_us) == pysoem.SAFEOP_STATE
    master.state = pysoem.OP_STATE
    master.send_processdata()
    master.receive_processdata(RECEIVE_TIMEOUT)
    master.write_state()
    for _ in range(100):
        master.send_processdata()
        master.receive_processdata(RECEIVE_TIMEOUT)
        if master.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE:
            break
    assert master.state_check(pysoem.OP_STATE, timeout_us) == pysoem.OP_STATE
    return size


def test_19_drives_to_op_identity_by_sdo_and_10000_cycles():
    with emulated_wire() as (ns, emu):
        master = _open(ns)
        try:
            n = master.config_init()
            assert n == 19, n
            for slave in master.slaves:
                assert (slave.man, slave.id) == (0x000000FB, 0x64400000)
            serials = []
            for slave in master.slaves:  # the CoE identity object, read by SDO
                vendor, product, revision, serial = (struct.unpack("<I", slave.sdo_read(0x1018, k))[0] for k in (1, 2, 3, 4))
                assert (vendor, product) == (0x000000FB, 0x64400000)
                assert revision == slave.rev
                serials.append(serial)
            assert len(set(serials)) == 19
            # EPOS3 PPM mapping: 25 bytes of outputs, 19 + 8 of inputs per drive
            _to_op(master, 19 * (25 + 27))
            assert master.expected_wkc == 3 * 19
            wrong = 0
            for _ in range(CYCLES):
                master.send_processdata()
                wrong += master.receive_processdata(RECEIVE_TIMEOUT) != master.expected_wkc
            assert wrong == 0
            status = emu.command("status")
            assert status["cycles"] >= CYCLES and all(s == 0x08 for s in status["al_states"])
            master.state = pysoem.INIT_STATE
            master.write_state()
        finally:
            master.close()
        code, err = emu.stop()
        assert code == 0 and "stopped after" in err
