"""The lockstep gate of the C and the Python client: which frames of the bus each tick of a VCU of the user's
gets. docs/protocol.md: tick k runs on the TickFrames frames the plant sent before its SIL_Tick k, and on
no other; frames that are not the run's (another sender's on the plant's IDs, a late frame of an earlier
tick) must not shift every later tick's input.

Both clients are driven here by the same scripted bus: the C library with its socket calls (poll, recvfrom,
sendto) replaced by a script player, the Python LockstepNode with a bus object that plays the script. Each
scripted plant frame carries its tick (and its sender) in its last byte, and each tick prints what it got.
A real run with a spoofer on the bus, for both examples, is at the end.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
import threading
import time

import can
import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "harness"))
from evsil_harness import client  # noqa: E402

LIB = ROOT / "clients" / "c"
SESSION = 0x4AD0
PLANT, OTHER, OWN = 5001, 5002, 4000  # the senders' UDP ports on 127.0.0.1 (OWN: the VCU's send socket)
ESC, MCU, BMS = 0x140, 0x120, 0x130

# The C library, its socket calls replaced by a player of the script in argv[1]:
#   F PORT ID TAG          a frame (8 bytes, TAG in byte 7) from 127.0.0.1:PORT
#   T PORT INDEX N END     SIL_Tick (this session) from PORT
#   J PORT                 a datagram that is no frame
#   JUNK                   from here on, junk datagrams for ever
#   P MS                   nothing arrives for MS ms of wall time
# After the script, nothing arrives (the peer timeout ends the run unless a TickEnd did).
FAKE = r"""
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>
#define SESSION 0x4AD0
#define OWN 4000
#ifndef STALE
#define STALE(st) ((st).stale_frames)
#endif
static int fake_poll(struct pollfd *fds, nfds_t n, int timeout);
static ssize_t fake_recvfrom(int fd, void *buf, size_t len, int flags, struct sockaddr *src, socklen_t *sl);
static ssize_t fake_sendto(int fd, const void *buf, size_t len, int flags, const struct sockaddr *dst, socklen_t dl);
#define poll fake_poll
#define recvfrom fake_recvfrom
#define sendto fake_sendto
#include "evsil.c"
#undef poll
#undef recvfrom
#undef sendto

typedef struct { char kind; unsigned port; unsigned long a, b, c; } entry;
static entry script[8192];
static int n_script, at;
static double pause_until = -1;
static bool junk_forever;
static unsigned long acks;

static double now_s(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + t.tv_nsec / 1e9; }
static void sleep_ms(double ms) { if (ms <= 0) return; struct timespec d = {(time_t)(ms / 1000), (long)((ms - 1000 * (time_t)(ms / 1000)) * 1e6)}; nanosleep(&d, NULL); }

/* Readable unless the script pauses or is over. */
static int fake_poll(struct pollfd *fds, nfds_t n, int timeout) {
    (void)fds; (void)n;
    if (junk_forever) return 1;
    while (at < n_script && script[at].kind == 'P') {
        if (pause_until < 0) pause_until = now_s() + script[at].a / 1000.0;
        double left = (pause_until - now_s()) * 1000;
        if (left <= 0) { at++; pause_until = -1; continue; }
        sleep_ms(timeout < left ? timeout : left);
        return 0;
    }
    if (at < n_script) return 1;
    sleep_ms(timeout);
    return 0;
}

static ssize_t fake_recvfrom(int fd, void *buf, size_t len, int flags, struct sockaddr *src, socklen_t *sl) {
    (void)fd; (void)flags; (void)len;
    struct sockaddr_in a; memset(&a, 0, sizeof a);
    a.sin_family = AF_INET; a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    evsil_frame f; memset(&f, 0, sizeof f); f.len = 8;
    entry e = junk_forever ? (entry){'J', 9, 0, 0, 0} : script[at];
    if (!junk_forever) at++;
    if (e.kind == 'X') { junk_forever = true; e = (entry){'J', 9, 0, 0, 0}; }
    a.sin_port = htons((uint16_t)e.port);
    memcpy(src, &a, sizeof a); *sl = sizeof a;
    if (e.kind == 'J') { memcpy(buf, "\xc1junk", 5); return 5; }
    if (e.kind == 'F') { f.id = (uint32_t)e.a; f.data[7] = (uint8_t)e.b; }
    else { /* T */
        f.id = 0x700;
        evsil_set_raw(f.data, 0, 32, e.a); evsil_set_raw(f.data, 32, 8, e.b);
        evsil_set_raw(f.data, 40, 1, 1); evsil_set_raw(f.data, 41, 1, e.c);
        evsil_set_raw(f.data, 48, 16, SESSION);
    }
    return (ssize_t)encode(&f, 1.0, buf);
}

static ssize_t fake_sendto(int fd, const void *buf, size_t len, int flags, const struct sockaddr *dst, socklen_t dl) {
    (void)fd; (void)flags; (void)dst; (void)dl;
    evsil_frame f;
    if (decode(buf, len, &f) && f.id == 0x701 && evsil_get_raw(f.data, 0, 32) != 0xFFFFFFFFu) acks++;
    return (ssize_t)len;
}

static int tick(void *user, uint64_t index, const evsil_frame *in, int n_in, evsil_frame *out, int max_out) {
    (void)user; (void)out; (void)max_out;
    printf("tick %llu:", (unsigned long long)index);
    for (int i = 0; i < n_in; i++) printf(" %X@%u", (unsigned)in[i].id, (unsigned)in[i].data[7]);
    printf("\n");
    return 0;
}

int main(int argc, char **argv) {
    FILE *sf = fopen(argv[1], "r");
    char line[128];
    while (sf && fgets(line, sizeof line, sf) && n_script < 8192) {
        entry e = {0, 0, 0, 0, 0};
        if (sscanf(line, "F %u %lx %lu", &e.port, &e.a, &e.b) == 3) e.kind = 'F';
        else if (sscanf(line, "T %u %lu %lu %lu", &e.port, &e.a, &e.b, &e.c) == 4) e.kind = 'T';
        else if (sscanf(line, "J %u", &e.port) == 1) e.kind = 'J';
        else if (sscanf(line, "P %lu", &e.a) == 1) e.kind = 'P';
        else if (strncmp(line, "JUNK", 4) == 0) e.kind = 'X';
        else continue;
        script[n_script++] = e;
    }
    if (sf) fclose(sf);
    evsil_bus bus; memset(&bus, 0, sizeof bus);
    bus.kind = KIND_UDP; bus.rx_fd = 100; bus.tx_fd = 101;
    bus.own_addr = htonl(INADDR_LOOPBACK); bus.own_port = OWN;
    snprintf(bus.desc, sizeof bus.desc, "scripted");
    evsil_run_opts o; evsil_run_opts_default(&o);
    o.session = SESSION; o.report_path = NULL;
    o.peer_timeout_s = argc > 2 ? atof(argv[2]) : 0.5;
    evsil_run_stats st; o.stats = &st;
    int rc = evsil_run_lockstep(&bus, &o, tick, NULL);
    printf("rc %d\n", rc);
    printf("ticks %llu acks %lu foreign %llu stale %llu missing %llu overflow %llu stray %llu\n",
           (unsigned long long)st.ticks, acks, (unsigned long long)st.foreign_frames,
           (unsigned long long)STALE(st), (unsigned long long)st.lockstep_missing_frames,
           (unsigned long long)st.rx_overflow, (unsigned long long)st.stray_markers);
    printf("reason %s\n", st.exit_reason);
    return 0;
}
"""


@pytest.fixture(scope="module")
def c_gate(tmp_path_factory):
    """Runs a script through the C client's evsil_run_lockstep: (tick lines, counts, exit reason)."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc)")
    d = tmp_path_factory.mktemp("cgate")
    src = d / "fake.c"
    src.write_text(FAKE)
    exe = d / "fake"
    # (-DSTALE: a library from before stale_frames, to see these tests fail on it.)
    stale = [] if "stale_frames" in (LIB / "evsil.h").read_text() else ["-DSTALE(st)=0"]
    r = subprocess.run(["cc", "-std=c99", "-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                        "-Wall", *stale, f"-I{LIB}", "-o", str(exe), str(src), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

    def run(script: list[str], peer_timeout_s: float = 0.5):
        sf = d / "script.txt"
        sf.write_text("\n".join(script) + "\n")
        r = subprocess.run([str(exe), str(sf), str(peer_timeout_s)], capture_output=True, text=True, timeout=60)
        assert "Sanitizer" not in r.stderr and "runtime error" not in r.stderr, r.stderr[-3000:]
        assert r.returncode == 0, r.stderr
        return parse(r.stdout)

    return run


def parse(out: str):
    ticks, counts, reason = {}, {}, ""
    for line in out.splitlines():
        if line.startswith("tick "):
            k, _, rest = line[5:].partition(":")
            ticks[int(k)] = rest.split()
        elif line.startswith("ticks "):
            w = line.split()
            counts.update({w[i]: int(w[i + 1]) for i in range(0, len(w), 2)})
        elif line.startswith("rc "):
            counts["rc"] = int(line.split()[1])
        elif line.startswith("reason "):
            reason = line[7:]
    return ticks, counts, reason


# The same script played to the Python client: a bus whose recv_from hands out the script's messages with
# their senders, pauses as scripted, and then nothing (or junk, through a real ClientUdpBus: below).
class ScriptBus:
    def __init__(self, script: list[str]):
        self.script = [s.split() for s in script]
        self.pause_until = None
        self.sent: list[can.Message] = []

    def recv_from(self, timeout):
        while self.script and self.script[0][0] == "P":
            if self.pause_until is None:
                self.pause_until = time.monotonic() + int(self.script[0][1]) / 1000
            left = self.pause_until - time.monotonic()
            if left <= 0:
                self.script.pop(0)
                self.pause_until = None
                continue
            time.sleep(min(timeout, left))
            return None, None
        if not self.script:
            time.sleep(timeout)
            return None, None
        e = self.script.pop(0)
        port = int(e[1])
        if e[0] == "F":
            data = bytes(7) + bytes([int(e[3])])
            return can.Message(arbitration_id=int(e[2], 16), data=data, is_extended_id=False), ("127.0.0.1", port)
        if e[0] == "T":
            index, n, end = int(e[2]), int(e[3]), int(e[4])
            d = index.to_bytes(4, "little") + bytes([n, 0x01 | (0x02 if end else 0)]) + SESSION.to_bytes(2, "little")
            return can.Message(arbitration_id=0x700, data=d, is_extended_id=False), ("127.0.0.1", port)
        raise AssertionError(f"not scripted for Python: {e}")

    def send(self, msg):
        self.sent.append(msg)


class Recorder(client.LockstepNode):
    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.got: dict[int, list[str]] = {}

    def tick(self, now, frames):
        self.got[round(now * 100)] = [f"{f.arbitration_id:X}@{f.data[7]}" for f in frames]
        return []


def py_gate(script: list[str], peer_timeout_s: float = 0.5):
    node = Recorder(bus="udp", session=SESSION, secoc=False, peer_timeout_s=peer_timeout_s)
    bus = ScriptBus(script)
    rc = node._lockstep(bus)
    acks = [m for m in bus.sent if m.arbitration_id == 0x701 and m.data[:4] != b"\xff\xff\xff\xff"]
    rep = node.report()
    counts = {"rc": rc, "ticks": node.ticks, "acks": len(acks), "foreign": rep["foreign_frames"],
              "stale": rep["counters"].get("stale_frames", 0), "missing": rep["lockstep_missing_frames"],
              "overflow": rep["counters"].get("rx_overflow", 0), "stray": rep["stray_markers"]}
    return node.got, counts, node.exit_reason


def tick_frames(k: int, port: int = PLANT, tag: int | None = None) -> list[str]:
    """The plant's three frames of tick k, tagged k."""
    t = k if tag is None else tag
    return [f"F {port} {MCU:x} {t}", f"F {port} {BMS:x} {t}", f"F {port} {ESC:x} {t}"]


def marker(k: int, n: int = 3, end: bool = False, port: int = PLANT) -> str:
    return f"T {port} {k} {n} {int(end)}"


def clean(k: int) -> list[str]:
    return [f"{MCU:X}@{k}", f"{BMS:X}@{k}", f"{ESC:X}@{k}"]


@pytest.fixture(params=["c", "python"])
def gate(request, c_gate):
    return c_gate if request.param == "c" else py_gate


# -- a plant that goes silent while junk keeps arriving ----------------------------------------------------

def test_the_peer_timeout_holds_while_junk_keeps_arriving(c_gate):
    """evsil_bus_recv read undecodable datagrams (and own echoes) one after the other without looking at the
    clock: a stream of them kept the lockstep VCU waiting for a plant that was gone, for ever."""
    ticks, counts, reason = c_gate([*tick_frames(0), marker(0), "JUNK"], peer_timeout_s=0.3)
    assert ticks == {0: clean(0)}
    assert counts["rc"] == 1 and reason.startswith("the plant was silent for 0 s (waiting for tick 1)"), reason


JUNK_FOREVER = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import can
from evsil_harness import client

class Junk:
    '''A socket that delivers SIL_Tick 0 of the session, then datagrams that are no frame, for ever.'''
    def __init__(self):
        from can.interfaces.udp_multicast.utils import pack_message
        d = (0).to_bytes(4, "little") + bytes([0, 1]) + (0x4AD0).to_bytes(2, "little")
        self.first = pack_message(can.Message(arbitration_id=0x700, data=d, is_extended_id=False))
    def recvmsg(self, n, c):
        data, self.first = (self.first, None) if self.first is not None else (b"\xc1junk", None)
        return data, [], 0, ("127.0.0.1", 9)
    def fileno(self):
        return 0
    def close(self):
        pass

class Bus(client._udp_bus_class()):  # the client's UDP bus on that socket; what it sends goes nowhere
    def send(self, msg, timeout=None):
        pass

bus = Bus.__new__(Bus)
bus._rx, bus._own, bus._cmsg, bus._channel, bus.own_echoes, bus.malformed = Junk(), ("127.0.0.1", 4000), 64, "x", 0, 0
t0 = time.monotonic()
assert bus.recv_from(0.2)[0] is not None  # the marker
assert bus.recv_from(0.2) == (None, None)
class Quiet(client.LockstepNode):
    def tick(self, now, frames):
        return []
bus._rx = Junk()
node = Quiet(bus="udp", session=0x4AD0, secoc=False, peer_timeout_s=0.3)
print(node._lockstep(bus), node.exit_reason, bus.malformed > 100)
"""


def test_the_python_clients_peer_timeout_holds_while_junk_keeps_arriving(tmp_path):
    """The harness's EvsilUdpBus.recv reads undecodable datagrams one after the other without looking at the
    clock (harness/evsil_harness/udpbus.py): the Python client now receives through its own bus
    (client.open_client_bus), which returns when its timeout has passed."""
    script = tmp_path / "junk.py"
    script.write_text(JUNK_FOREVER)
    r = subprocess.run([sys.executable, str(script), str(ROOT / "harness")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split(" ", 1)[1].startswith("the plant was silent for 0 s (waiting for tick 1)"), r.stdout
    assert r.stdout.split(" ", 1)[0] == "1" and r.stdout.strip().endswith("True"), r.stdout


# -- which frames a tick gets --------------------------------------------------------------------------------

def run_ticks(*ticks: list[str]) -> list[str]:
    out = []
    for t in ticks:
        out += t
    return out


def test_a_late_frame_does_not_shift_the_later_ticks(gate):
    """ESC_State of tick 1 comes after the 250 ms grace: tick 1 runs without it (counted missing). The clients
    then took the oldest TickFrames frames at every later marker: every later tick ran on the frames of the
    tick before (the late ESC_State, then each tick's ESC_State one tick late), for the rest of the run."""
    script = run_ticks(tick_frames(0), [marker(0)],
                       tick_frames(1)[:2], [marker(1), "P 300", f"F {PLANT} {ESC:x} 1"],
                       *[tick_frames(k) + [marker(k, end=k == 5)] for k in range(2, 6)])
    ticks, counts, reason = gate(script)
    assert ticks == {0: clean(0), 1: clean(1)[:2], **{k: clean(k) for k in range(2, 6)}}, ticks
    assert counts["missing"] == 1 and counts["stale"] == 1, counts
    assert counts["rc"] == 0 and reason == "scenario end" and counts["acks"] == 6, (counts, reason)


def test_frames_of_another_sender_on_the_plants_ids_are_foreign(gate):
    """Another sender's ESC_State (a spoofer, a replay, another bench) went into the tick like the plant's,
    and shifted every later tick by one frame; its SIL_Tick of the run's session was taken for the plant's
    (the tick ran before the plant's frames were there)."""
    script = run_ticks([f"F {OTHER} {ESC:x} 98"],            # before the plant's first marker: dropped then
                       tick_frames(0), [marker(0)],
                       [f"F {OTHER} {ESC:x} 99"], tick_frames(1)[:2], [marker(1, port=OTHER)],
                       [f"F {OTHER} {ESC:x} 99"], tick_frames(1)[2:], [marker(1)],
                       *[tick_frames(k) + [marker(k, end=k == 4)] for k in range(2, 5)])
    ticks, counts, reason = gate(script)
    assert ticks == {k: clean(k) for k in range(5)}, ticks
    assert counts["foreign"] == 4 and counts["stale"] == 0 and counts["stray"] == 0, counts
    assert counts["rc"] == 0 and reason == "scenario end", (counts, reason)


def test_a_flood_on_the_plants_ids_does_not_starve_the_ticks(gate):
    """300 frames on ESC_State's ID filled the 256 waiting places, and the clients then dropped the plant's
    own frames (the newest) for good. Now another sender's are foreign, and a flood from the plant's own
    address (a gateway gone wild, say) costs only the oldest: each tick still gets its own frames."""
    flood_other = [f"F {OTHER} {ESC:x} 99"] * 300
    flood_plant = [f"F {PLANT} {ESC:x} 99"] * 300
    script = run_ticks(tick_frames(0), [marker(0)],
                       flood_other, tick_frames(1), [marker(1)],
                       flood_plant, tick_frames(2), [marker(2)],
                       *[tick_frames(k) + [marker(k, end=k == 4)] for k in range(3, 5)])
    ticks, counts, reason = gate(script)
    assert ticks == {k: clean(k) for k in range(5)}, ticks
    assert counts["foreign"] == 300, counts
    # 303 plant-address frames for 256 places: 47 went as the queue filled, the other 253 at the marker.
    assert counts["overflow"] == 47 and counts["stale"] == 253, counts
    assert counts["rc"] == 0 and reason == "scenario end", (counts, reason)


# -- a real run with a spoofer on the bus --------------------------------------------------------------------

PY_VCU = f"{sys.executable} examples/vcu-python/vcu.py"


def evsil_run(out: pathlib.Path, bus: str, vcu: str, duration: float) -> subprocess.CompletedProcess:
    return subprocess.run([str(ROOT / "target/release/evsil"), "run", "nedc", "--set", f"duration={duration}",
                           "--bus", bus, "--out", str(out), "--quiet", "--vcu", vcu],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)


@pytest.mark.parametrize("vcu", ["c", "py"])
def test_a_spoofer_on_the_plants_ids_changes_nothing_in_a_lockstep_run(netns, tmp_path, vcu):
    """A third sender puts valid ESC_State frames (E2E right, VehicleSpeed 0) on the bus all through a lockstep
    run of the example VCU: the run's trace is the one of the run without it, frame for frame (the clients
    took them as the plant's, and every later tick ran on the wrong frames)."""
    from evsil_harness import e2e
    from evsil_harness.bench import load_db
    from evsil_harness.udpbus import open_bus

    r = subprocess.run(["make", "-s", "-C", str(ROOT / "examples" / "vcu-c")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    prog = "examples/vcu-c/vcu" if vcu == "c" else PY_VCU
    bus = "udp:239.74.163.12:43212"
    clean_out, spoofed_out = tmp_path / "clean", tmp_path / "spoofed"
    r = evsil_run(clean_out, bus, prog, 30)
    assert r.returncode == 0, r.stderr

    db = load_db()
    esc = db.get_message_by_name("ESC_State")
    payload = bytearray(esc.encode({s.name: 0 for s in esc.signals}, strict=False))
    payload[0] = e2e.crc(esc.frame_id, payload)
    spoof = can.Message(arbitration_id=esc.frame_id, data=bytes(payload), is_extended_id=False)
    done, sent = threading.Event(), [0]

    def spoofer():
        with open_bus(bus) as b:
            while not done.is_set():
                b.send(spoof)
                sent[0] += 1
                time.sleep(0.001)

    t = threading.Thread(target=spoofer, daemon=True)
    t.start()
    try:
        r = evsil_run(spoofed_out, bus, prog, 30)
    finally:
        done.set()
        t.join(10)
    assert r.returncode == 0, r.stderr + (spoofed_out / "vcu.log").read_text()[-2000:]
    clean, spoofed = ((d / "trace.csv").read_text().splitlines() for d in (clean_out, spoofed_out))
    first = next((i for i, (a, b) in enumerate(zip(clean, spoofed)) if a != b), None)
    assert first is None and len(clean) == len(spoofed) == 3002, \
        f"the spoofed run's trace differs from row {first}: {spoofed[first] if first else ''}"
    rep = json.loads((spoofed_out / "vcu.json").read_text())
    assert sent[0] > 100 and rep["foreign_frames"] > 100, (sent, rep["foreign_frames"])
    assert rep["counters"]["stale_frames"] == 0 and rep["lockstep_missing_frames"] == 0, rep
