"""Issue 18 item 8: the simulated Dynamixel bus resynchronises on the next ``FF FF`` header after
any malformed packet, as real servos do; after each fuzzed input the next valid PING is answered."""

from __future__ import annotations

import numpy as np
import pytest

from cocoa_db.fieldbus.dynamixel import (
    ERR_RANGE, PING, READ, TABLE_SIZE, ServoChain, instruction_packet, status_packet,
)

IDS = (1, 2, 3)


def _garbage(rng, kind: str) -> bytes:
    if kind == "random":
        return bytes(rng.integers(0, 256, size=int(rng.integers(1, 80))).astype(np.uint8))
    if kind == "partial header":
        return bytes([0xFF, 0xFF, int(rng.choice(IDS))])[: int(rng.integers(1, 4))]
    if kind == "length beyond the packet":        # a header announcing more bytes than follow
        return bytes([0xFF, 0xFF, int(rng.choice(IDS)), int(rng.integers(8, 256)), READ, 36])
    if kind == "bad checksum":
        p = bytearray(instruction_packet(int(rng.choice(IDS)), READ, [36, 2]))
        p[-1] ^= 0xFF
        return bytes(p)
    if kind == "truncated packet":
        p = instruction_packet(int(rng.choice(IDS)), READ, [36, 2])
        return p[: int(rng.integers(2, len(p)))]
    raise ValueError(kind)


KINDS = ("random", "partial header", "length beyond the packet", "bad checksum", "truncated packet")


@pytest.mark.parametrize("split", [False, True], ids=["whole writes", "byte by byte"])
def test_the_next_ping_is_answered_after_any_malformed_input(split):
    rng = np.random.default_rng(8)
    chain = ServoChain(list(IDS))
    for trial in range(300):
        kind = KINDS[trial % len(KINDS)]
        junk = _garbage(rng, kind)
        sid = int(rng.choice(IDS))
        ping = instruction_packet(sid, PING)
        data = junk + ping
        out = b"".join(chain.process(data[i:i + 1]) for i in range(len(data))) if split else chain.process(data)
        assert out.endswith(status_packet(sid, 0)), (trial, kind, junk.hex(), out.hex())
    # nothing is left over to swallow the next packet
    assert chain.process(instruction_packet(2, PING)) == status_packet(2, 0)


def test_reads_past_the_control_table_are_refused_and_the_bus_goes_on():
    chain = ServoChain([1])
    for addr, n in ((TABLE_SIZE - 1, 2), (0, TABLE_SIZE + 1), (TABLE_SIZE, 1), (255, 255)):
        assert chain.process(instruction_packet(1, READ, [addr, n])) == status_packet(1, ERR_RANGE)
        assert chain.process(instruction_packet(1, PING)) == status_packet(1, 0)


def test_a_valid_packet_split_across_writes_is_still_one_packet():
    chain = ServoChain([1])
    p = instruction_packet(1, READ, [36, 2])
    assert chain.process(p[:3]) == b"" and chain.process(p[3:5]) == b""
    out = chain.process(p[5:])
    assert out[:5] == bytes([0xFF, 0xFF, 1, 4, 0]) and len(out) == 8
