"""The emulated EtherCAT segment on a network interface, and private network namespaces.

:class:`WireEmulator` binds an ``AF_PACKET`` raw socket to EtherType 0x88A4 on one interface,
hands every frame that arrives to an :class:`~cocoa_db.fieldbus.esc.EscSegment` and sends the
answer straight back; after each cyclic frame it runs one SYNC0 period of the drives, so the
mechanics advance one control period per process-data frame whatever the wall clock does.
Frames the socket saw leaving (``PACKET_OUTGOING``) are dropped. No IP is used: the
interface needs no address.

Fault injection and read-out while it runs go through :meth:`WireEmulator.command` (one text
line, one JSON answer), which the serving thread executes between frames: ``lose N``, ``miss
NAME N``, ``cut K`` (slaves behind position K unreachable; ``cut -1``: nothing answers),
``restore``, ``status`` (states, cycles, simulated time and the true joint positions).
``cocoa-db fieldbus emulate`` reads these lines on its standard input.

:class:`Netns` makes a private network namespace with a veth pair whose ends carry no IP
(IPv6 off), for tests and benchmarks; :func:`in_netns` runs the calling thread inside one,
so a socket opened there (a SOEM master's) stays bound to that namespace's interface.
"""

from __future__ import annotations

import contextlib
import gc
import ctypes
import json
import os
import queue
import shutil
import socket
import subprocess
import threading
import time
import uuid

import numpy as np

from cocoa_db import accel
from cocoa_db.errors import FieldbusFault, InvalidInput, MissingDependency
from cocoa_db.fieldbus.esc import ETHERTYPE, EscSegment

PACKET_OUTGOING = 4
CLONE_NEWNET = 0x40000000


class WireEmulator:
    """Serve ``segment`` on ``iface``.

    ``poll``: ``"block"`` (wait in ``recv`` with a short timeout: little CPU) or ``"busy"``
    (spin on a non-blocking socket: lower latency, one core busy); ``plants``: objects with a
    ``q_joint`` ``(N,)`` array per bank, reported by ``status``.
    """

    def __init__(self, segment: EscSegment, iface: str, *, poll: str = "block", plants=None):
        if poll not in ("block", "busy"):
            raise InvalidInput(f"poll must be 'block' or 'busy', got {poll!r}")
        self.segment, self.iface, self.poll = segment, iface, poll
        self.plants = list(plants or [])
        accel.warm_up()   # a kernel compiled during the first frames would stall the master's mailbox
        # and a full garbage collection over what is loaded by now (numba: ~117k objects, ~45 ms)
        # would stall a frame past the master's timeout: later collections skip those objects
        gc.freeze()
        self._commands: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        try:
            self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE))
            self.sock.bind((iface, ETHERTYPE))
        except PermissionError as exc:
            raise FieldbusFault(f"cannot open a raw socket on {iface!r}: {exc} (needs CAP_NET_RAW)") from None
        except OSError as exc:
            raise InvalidInput(f"iface {iface!r}: {exc.strerror or exc}; give an existing network interface") from None
        if poll == "busy":
            self.sock.setblocking(False)
        else:
            self.sock.settimeout(0.005)

    def stop(self) -> None:
        """Make :meth:`serve` return (from any thread or a signal handler)."""
        self._stop.set()

    def command(self, line: str, *, timeout: float = 5.0) -> dict:
        """Run one control line in the serving thread and return its answer (see the module)."""
        box: queue.Queue = queue.Queue()
        self._commands.put((line, box))
        try:
            return box.get(timeout=timeout)
        except queue.Empty:
            raise FieldbusFault(f"the emulator did not answer {line!r} within {timeout} s") from None

    def serve(self, *, max_frames: int | None = None) -> int:
        """Answer frames until :meth:`stop` (or ``max_frames``); returns the frames answered."""
        seg, sock, busy = self.segment, self.sock, self.poll == "busy"
        try:
            while not self._stop.is_set() and (max_frames is None or seg.frames < max_frames):
                try:
                    frame, addr = sock.recvfrom(2048)
                except (BlockingIOError, socket.timeout):
                    self._idle()
                    if busy:
                        time.sleep(0)
                    continue
                if addr[2] == PACKET_OUTGOING:
                    continue
                reply, cyclic = seg.process(frame)
                if reply is not None and seg.reachable():
                    sock.send(reply)
                if cyclic:
                    seg.sync()
                if not self._commands.empty():
                    self._run_commands()
        finally:
            sock.close()
        return seg.frames

    def _idle(self) -> None:
        self.segment.check_watchdogs()
        if not self._commands.empty():
            self._run_commands()

    def _run_commands(self) -> None:
        while True:
            try:
                line, box = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                box.put(self._execute(line))
            except (InvalidInput, ValueError, IndexError) as exc:
                box.put({"ok": False, "error": str(exc)})

    def _execute(self, line: str) -> dict:
        words = line.split()
        seg = self.segment
        if not words:
            raise InvalidInput("empty command; commands are lose N, miss NAME N, cut K, restore, status")
        verb = words[0]
        if verb == "lose":
            seg.lose_frames(int(words[1]))
        elif verb == "miss":
            seg.miss_frames(words[1], int(words[2]))
        elif verb == "cut":
            seg.cut_link(int(words[1]))
        elif verb == "restore":
            seg.cut_link(None)
        elif verb != "status":
            raise InvalidInput(f"unknown command {verb!r}; commands are lose N, miss NAME N, cut K, restore, status")
        return {"ok": True, **self.status()}

    def status(self) -> dict:
        seg = self.segment
        q = [float(v) for p in self.plants for v in np.asarray(p.q_joint)]
        return {"frames": seg.frames, "cycles": seg.cycles, "time": seg.time, "reachable": seg.reachable(),
                "names": [s.name for s in seg.slaves], "al_states": [int(s.al_state) | (0x10 if s.error else 0) for s in seg.slaves],
                "al_codes": [s.code for s in seg.slaves], "q_joint": q}


def read_commands(emulator: WireEmulator, stream, out) -> threading.Thread:
    """Feed lines of ``stream`` to ``emulator.command`` and write each answer as a JSON line
    to ``out`` (a daemon thread; it ends with the stream)."""
    def run():
        for line in stream:
            if not line.strip():
                continue
            try:
                answer = emulator.command(line)
            except FieldbusFault as exc:
                answer = {"ok": False, "error": str(exc)}
            out.write(json.dumps(answer) + "\n")
            out.flush()

    t = threading.Thread(target=run, name="emulator-commands", daemon=True)
    t.start()
    return t


# -- network namespaces --------------------------------------------------------------------
def netns_unavailable() -> str | None:
    """Why this process cannot make a network namespace with a veth pair, or None if it can."""
    if not hasattr(socket, "AF_PACKET"):
        return "no AF_PACKET sockets on this system"
    if shutil.which("ip") is None:
        return "the iproute2 'ip' command is missing"
    if os.geteuid() != 0:
        return "needs CAP_NET_ADMIN (run as root) to create a network namespace and a veth pair"
    probe = f"cocoa-probe-{uuid.uuid4().hex[:8]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode:
        return f"'ip netns add' failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Netns:
    """A private network namespace holding a veth pair ``master_iface`` <-> ``slave_iface``,
    both up, IPv6 off (no IP traffic at all). Removed by :meth:`close` (or the ``with`` exit)."""

    def __init__(self, prefix: str = "cocoa"):
        reason = netns_unavailable()
        if reason:
            raise MissingDependency(f"cannot make a network namespace: {reason}")
        tag = uuid.uuid4().hex[:6]
        self.name = f"{prefix}-{tag}"
        self.master_iface, self.slave_iface = f"ecm{tag}", f"ecs{tag}"
        self._run("ip", "netns", "add", self.name)
        try:
            self._run("ip", "link", "add", self.master_iface, "type", "veth", "peer", "name", self.slave_iface)
            for iface in (self.master_iface, self.slave_iface):
                self._run("ip", "link", "set", iface, "netns", self.name)
            self._run("ip", "netns", "exec", self.name, "sysctl", "-q", "-w", "net.ipv6.conf.all.disable_ipv6=1",
                      "net.ipv6.conf.default.disable_ipv6=1", f"net.ipv6.conf.{self.master_iface}.disable_ipv6=1",
                      f"net.ipv6.conf.{self.slave_iface}.disable_ipv6=1")
            for iface in (self.master_iface, self.slave_iface):
                self._run("ip", "-n", self.name, "link", "set", iface, "up")
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _run(*cmd: str) -> None:
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            raise FieldbusFault(f"{' '.join(cmd)} failed: {r.stderr.strip()}")

    def exec_prefix(self) -> list[str]:
        """The command prefix that runs a program inside the namespace."""
        return ["ip", "netns", "exec", self.name]

    def link(self, iface: str, up: bool) -> None:
        """Cut (``up=False``) or restore one end of the pair."""
        self._run("ip", "-n", self.name, "link", "set", iface, "up" if up else "down")

    def close(self) -> None:
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)

    def __enter__(self) -> "Netns":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class EmulatorProcess:
    """``cocoa-db fieldbus emulate --commands`` running inside namespace ``ns`` on its
    ``slave_iface``: :meth:`command` sends one control line and returns the JSON answer,
    :meth:`stop` ends it with SIGTERM. ``args`` are more options of the command."""

    def __init__(self, ns: "Netns", *args: str, python: str | None = None):
        import sys

        cmd = ns.exec_prefix() + [python or sys.executable, "-c", "from cocoa_db.cli.main import cli; cli()", "fieldbus",
                                  "emulate", "--iface", ns.slave_iface, "--commands", *args]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stderr.readline()  # "emulating N EPOS3 drives ..." once it listens
        if "emulating" not in line:
            self.proc.kill()
            raise FieldbusFault(f"the emulator did not start: {line}{self.proc.stderr.read()}")
        self.banner = line.strip()

    def command(self, line: str) -> dict:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def stop(self, timeout: float = 20.0) -> tuple[int, str]:
        """SIGTERM, then wait: ``(exit code, what it wrote on stderr)``."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return self.proc.returncode, err


@contextlib.contextmanager
def emulated_wire(*args: str):
    """A private namespace, a veth pair and the emulator on one end: yields ``(ns, emulator)``
    and removes all three afterwards."""
    with Netns() as ns:
        emu = EmulatorProcess(ns, *args)
        try:
            yield ns, emu
        finally:
            emu.stop()


@contextlib.contextmanager
def in_netns(name: str):
    """Run the calling thread inside network namespace ``name`` (``/run/netns/NAME``), then
    return it to where it was. Sockets opened inside stay in that namespace."""
    libc = ctypes.CDLL(None, use_errno=True)
    here = os.open(f"/proc/{os.getpid()}/task/{threading.get_native_id()}/ns/net", os.O_RDONLY)
    try:
        target = os.open(f"/run/netns/{name}", os.O_RDONLY)
    except FileNotFoundError:
        os.close(here)
        raise InvalidInput(f"no network namespace named {name!r} (/run/netns/{name})") from None
    try:
        if libc.setns(target, CLONE_NEWNET) != 0:
            raise FieldbusFault(f"setns into {name!r} failed: {os.strerror(ctypes.get_errno())}")
        try:
            yield
        finally:
            libc.setns(here, CLONE_NEWNET)
    finally:
        os.close(target)
        os.close(here)


__all__ = ["WireEmulator", "read_commands", "Netns", "netns_unavailable", "in_netns", "EmulatorProcess", "emulated_wire"]
