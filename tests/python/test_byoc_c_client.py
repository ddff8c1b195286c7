"""The client libraries on bad input. The C one (clients/c) is built here with the address and
undefined-behaviour sanitizers: what a user's tick function or a peer on the bus hands it must never write
past a buffer or run into undefined behaviour. Both must accept exactly what evsil accepts.

- a frame of more than 8 bytes is refused by evsil_bus_send (UDP and SocketCAN) and by the E2E functions;
- a datagram whose arbitration_id or dlc is a float out of range, NaN, or an ID beyond 29 bits is skipped;
- a SecOC key file is read as the Rust and Python parsers read it (dbc/src/secoc/keys.rs);
- bus URLs: `udp:GROUP:PORT@127.0.0.1` (loopback, as evsil accepts it and passes it on) opens, in the C
  and the Python client, and both examples run on it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import subprocess
import sys

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "harness"))
from evsil_harness import client, e2e, secoc  # noqa: E402

LIB = ROOT / "clients" / "c"

# A driver that includes evsil.c (its static decoder too) and runs one probe per command line.
PROBE = r"""
#define _GNU_SOURCE
#include "evsil.c"

static int unhex(const char *s, uint8_t *o, size_t max) {
    size_t n = 0;
    while (s[0] && s[1] && n < max) { unsigned v; if (sscanf(s, "%2x", &v) != 1) return -1; o[n++] = (uint8_t)v; s += 2; }
    return (int)n;
}

int main(int argc, char **argv) {
    if (argc < 2) return 2;
    const char *cmd = argv[1];
    if (strcmp(cmd, "send") == 0 && argc == 5) {          /* send udp|can LEN ID */
        evsil_bus b; memset(&b, 0, sizeof b);
        b.kind = argv[2][0] == 'u' ? KIND_UDP : KIND_CAN;
        b.rx_fd = b.tx_fd = -1;                             /* a send that gets as far as the socket fails */
        evsil_frame f; memset(&f, 0xAB, sizeof f);
        f.extended = false;
        f.len = (uint8_t)atoi(argv[3]);
        f.id = (uint32_t)strtoul(argv[4], NULL, 0);
        int rc = evsil_bus_send(&b, &f);
        printf("%d|%s|%llu\n", rc, rc ? strerror(errno) : "-", (unsigned long long)b.tx_errors);
        return 0;
    }
    if (strcmp(cmd, "e2e") == 0 && argc == 4) {           /* e2e LEN HEXDATA: crc, seal, ok */
        evsil_frame f; memset(&f, 0, sizeof f);
        f.id = 0x140;
        f.len = (uint8_t)atoi(argv[2]);
        uint8_t d[8]; int n = unhex(argv[3], d, 8);
        if (n < 0) return 2;
        memcpy(f.data, d, (size_t)n);
        int crc = evsil_e2e_crc(f.id, f.data, f.len);
        evsil_e2e_seal(&f);
        printf("%d %d %02x\n", crc, evsil_e2e_ok(&f) ? 1 : 0, f.data[0]);
        return 0;
    }
    if (strcmp(cmd, "decode") == 0 && argc == 3) {        /* decode HEXDATAGRAM */
        static uint8_t buf[4096]; int n = unhex(argv[2], buf, sizeof buf);
        if (n < 0) return 2;
        evsil_frame f;
        if (decode(buf, (size_t)n, &f)) printf("1 %x %d %u\n", (unsigned)f.id, f.extended ? 1 : 0, (unsigned)f.len);
        else printf("0\n");
        return 0;
    }
    if (strcmp(cmd, "keys") == 0 && argc == 2) {          /* keys (EVSIL_SECOC_KEYS): the keys, or the error */
        evsil_secoc s; char err[400] = "";
        if (evsil_secoc_init(&s, err, sizeof err) != 0) { printf("error %s\n", err); return 0; }
        printf("ok ");
        for (int i = 0; i < 16; i++) printf("%02x", s.key_motor[i]);
        printf(" ");
        for (int i = 0; i < 16; i++) printf("%02x", s.key_brake[i]);
        printf(" ");
        for (int i = 0; i < 16; i++) printf("%02x", s.key_status[i]);
        printf("\n");
        return 0;
    }
    if (strcmp(cmd, "open") == 0 && argc == 3) {          /* open URL */
        evsil_bus b; char err[300] = "";
        if (evsil_bus_open(&b, argv[2], err, sizeof err) != 0) { printf("error %s\n", err); return 0; }
        printf("ok %s\n", b.desc);
        evsil_bus_close(&b);
        return 0;
    }
    return 2;
}
"""


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    if shutil.which("cc") is None:
        pytest.skip("no C compiler (cc)")
    d = tmp_path_factory.mktemp("cprobe")
    src = d / "probe.c"
    src.write_text(PROBE)
    exe = d / "probe"
    # float-cast-overflow is not part of GCC's -fsanitize=undefined: asked for by name.
    r = subprocess.run(["cc", "-std=c99", "-g", "-O1", "-fsanitize=address,undefined,float-cast-overflow",
                        "-fno-sanitize-recover=all", f"-I{LIB}", "-o", str(exe), str(src), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

    def run(*args, env=None):
        r = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=30, env=env)
        assert "Sanitizer" not in r.stderr and "runtime error" not in r.stderr, r.stderr[-3000:]
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    return run


# -- frames longer than classic CAN -------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["udp", "can"])
def test_a_frame_of_more_than_8_bytes_is_refused_by_the_send(probe, kind):
    """The SocketCAN path copied f->len bytes into an 8-byte can_frame (len 9..255: a stack overflow)."""
    for n in (9, 16, 64, 255):
        rc, why, errors = probe("send", kind, n, 0x0A0).split("|")
        assert rc == "-1" and why == "Invalid argument" and errors == "1", (kind, n, why)
    # A base frame with a 12-bit ID is no frame either.
    assert probe("send", kind, 8, 0x800).split("|")[:2] == ["-1", "Invalid argument"]
    # A good frame gets as far as the socket (none here: a bad descriptor), not refused by the check.
    rc, why, errors = probe("send", kind, 8, 0x0A0).split("|")
    assert rc == "-1" and why == "Bad file descriptor" and errors == "1", why


def test_the_e2e_functions_refuse_a_payload_of_more_than_8_bytes(probe):
    """evsil_e2e_crc copied len - 1 bytes into a 10-byte buffer (len 12..255: a stack overflow)."""
    data = bytes([0, 0x13, 0x2C, 0x01, 0x55, 0x66, 0x77, 0x88])
    for n in range(2, 9):
        crc, ok, byte0 = probe("e2e", n, data.hex()).split()
        assert int(crc) == e2e.crc(0x140, data[:n]) and ok == "1", (n, crc)
        assert int(byte0, 16) == int(crc), "sealed"
    for n in (9, 12, 64, 255):
        crc, ok, byte0 = probe("e2e", n, data.hex()).split()
        assert (crc, ok, byte0) == ("-1", "0", "00"), f"len {n}: refused, the frame left as it was"


# -- datagrams that are no CAN frame -------------------------------------------------------------------

def datagram(**fields) -> str:
    """A python-can style message map with ``fields`` replacing the defaults, as hex."""
    import msgpack

    m = {"timestamp": 1.5, "arbitration_id": 0x140, "is_extended_id": False, "is_remote_frame": False,
         "is_error_frame": False, "channel": None, "dlc": 6, "data": bytes(6), "is_fd": False,
         "bitrate_switch": False, "error_state_indicator": False}
    m.update(fields)
    return msgpack.packb(m, use_bin_type=True).hex()


def test_the_decoder_skips_ids_and_lengths_out_of_range(probe):
    """A float arbitration_id of 1e20 or a dlc of -1e300 was cast to an integer (undefined behaviour), and an
    ID beyond 29 bits was taken as a frame."""
    assert probe("decode", datagram()) == "1 140 0 6"
    assert probe("decode", datagram(arbitration_id=320.0)) == "1 140 0 6", "a whole float is python-can's ID"
    assert probe("decode", datagram(arbitration_id=0x1FFFFFFF, is_extended_id=True)) == "1 1fffffff 1 6"
    for bad in (1e20, -1e20, -1.0, 2.0 ** 29, 320.5, math.inf, -math.inf, math.nan):
        assert probe("decode", datagram(arbitration_id=bad, is_extended_id=True)) == "0", bad
    for bad in (0x20000000, 0xFFFFFFFF, 2 ** 63, -1, -(2 ** 63)):
        assert probe("decode", datagram(arbitration_id=bad, is_extended_id=True)) == "0", bad
    for bad in (-1e300, 1e300, math.nan, math.inf, 6.5, -1, 2 ** 63, 9):
        assert probe("decode", datagram(dlc=bad)) == "0", bad
    assert probe("decode", datagram(dlc=6.0)) == "1 140 0 6"
    assert probe("decode", datagram(arbitration_id=0x800)) == "0", "an 11-bit frame with a 12-bit ID"
    # A float32 too (msgpack 0xCA): 1e20 as float32, and a float32 ID that is exact.
    one = bytes.fromhex(datagram(arbitration_id=7.0))
    pos = one.index(b"\xcb" + struct.pack(">d", 7.0))
    f32 = one[:pos] + b"\xca" + struct.pack(">f", 1e20) + one[pos + 9:]
    assert probe("decode", f32.hex()) == "0"


# -- the SecOC key file ----------------------------------------------------------------------------------

SECRET = "00112233445566778899aabbccddeeff"
OTHERS = "VCU_BrakeCmd = 101112131415161718191a1b1c1d1e1f\nVCU_Status = 202122232425262728292a2b2c2d2e2f\n"


def good(first: str = f"VCU_MotorCmd = {SECRET}\n") -> str:
    return first + OTHERS


#: Key files, the ones the C parser took and the Rust and Python parsers refuse first, then the edges on
#: which Rust's and Python's string functions differ (tests/python/test_faults_tools_keys.py checks that
#: evsil_harness.secoc reads them as the Rust nodes do).
KEY_FILES = {
    "good": good(),
    "a duplicate key": good(f"VCU_MotorCmd = {SECRET}\nVCU_MotorCmd = ffffff{SECRET[6:]}\n"),
    "text after the key": good(f"VCU_MotorCmd = {SECRET} trailing\n"),
    "a comment after the key": good(f"VCU_MotorCmd = {SECRET}  # motor\n"),
    "a 0x prefix": good(f"VCU_MotorCmd = 0x{SECRET[:30]}\n"),
    "signs in the hex": good("VCU_MotorCmd = -1+20304050607080900a0b0c0d0e0f\n"),
    "a space in the hex": good("VCU_MotorCmd = -1+1 0405060708090a0b0c0d0e0f\n"),
    "a name with a digit": good(f"VCU_MotorCmd2 = {SECRET}\n"),
    "the wrong way round": good(f"{SECRET} = VCU_MotorCmd\n"),
    "no =": good(f"VCU_MotorCmd {SECRET}\n"),
    "30 digits": good(f"VCU_MotorCmd = {SECRET[:30]}\n"),
    "34 digits": good(f"VCU_MotorCmd = {SECRET}00\n"),
    "a missing message": f"VCU_MotorCmd = {SECRET}\n",
    "upper case hex, no spaces, comments and blank lines": f"# keys\n\nVCU_MotorCmd={SECRET.upper()}\n  # more\n" + OTHERS,
    "crlf": good().replace("\n", "\r\n"),
    "no newline at the end": good().rstrip("\n"),
    "tabs and a vertical tab": good(f"\tVCU_MotorCmd\t=\t{SECRET}\x0b\n"),
    "a byte order mark": "\ufeff" + good(),
    "a byte order mark before a comment": "\ufeff# keys\n" + good(),
    "U+001C at a line's end": good(f"VCU_MotorCmd = {SECRET}\x1c\n"),
    "U+2028 between two keys": f"VCU_MotorCmd = {SECRET}\u2028" + OTHERS,
    "NEL at a line's end": good(f"VCU_MotorCmd = {SECRET}\x85\n"),
    "no-break and ideographic spaces around the key": good(f"VCU_MotorCmd =\u00a0{SECRET}\u3000\n"),
    "a NUL in the key": good(f"VCU_MotorCmd = {SECRET[:16]}\x00{SECRET[17:]}\n"),
}


@pytest.mark.parametrize("name", list(KEY_FILES))
def test_the_c_key_file_parser_accepts_what_the_nodes_accept(probe, tmp_path, name):
    """The C parser (sscanf %2x) took a second key for a message (the later one won), text after the key, a 0x
    prefix and signs in the hex, all of which evsil's nodes refuse: the VCU then signed with keys the plant
    does not have, and every command was rejected."""
    f = tmp_path / "keys.txt"
    f.write_bytes(KEY_FILES[name].encode())
    got = probe("keys", env={**os.environ, "EVSIL_SECOC_KEYS": str(f)})
    try:
        want = secoc.load_keys(f)
    except secoc.KeyFileError as e:
        assert got.startswith(f"error SecOC key file {f}"), (name, got)
        assert "00112233" not in got and "ffffff" not in got, f"a key in the message: {got}"
        why = str(e).split(": ", 1)[1].split(" (")[0]  # e.g. "a second key for VCU_MotorCmd"
        if why.startswith("the text before `=`"):  # Rust's wording differs a little from Python's here
            assert "the text before `=` is not a message name (not shown: it may hold key material" in got, got
        elif "byte order mark" not in why:  # Python says so; the C parser refuses it as Rust does
            assert why in got, (name, got)
        return
    assert got == "ok " + " ".join(want[i].hex() for i in (0x0A0, 0x0A1, 0x0A2)), (name, got)


def test_the_c_key_file_parser_refuses_what_is_no_key_file(probe, tmp_path):
    f = tmp_path / "keys.txt"
    env = {**os.environ, "EVSIL_SECOC_KEYS": str(f)}
    body = good()
    f.write_text(body + "#" * (65536 - len(body)))  # exactly 64 kB: a key file
    assert probe("keys", env=env).startswith("ok 00112233")
    f.write_text(body + "#" * (65536 - len(body) + 1))
    assert "larger than 65536 bytes, not a key file" in probe("keys", env=env)
    f.write_bytes(good().encode() + b"# \xff\xfe\n")
    assert "not UTF-8 text" in probe("keys", env=env)
    f.unlink()
    assert "cannot read it (No such file or directory)" in probe("keys", env=env)


# -- bus URLs ----------------------------------------------------------------------------------------------

URL_OK = ["udp", "udp:239.74.163.9", "udp:239.74.163.9:43199", "udp:239.74.163.9:43199@127.0.0.1",
          "udp:239.74.163.9:43199@127.0.0.2", "udp:@127.0.0.1", "udp::43199"]
URL_BAD = {"udp:239.74.163.9:43199@10.1.2.3": "loopback only", "udp:239.74.163.9:43199@eth0": "after '@' must be",
           "udp:239.74.163.9:43199x": "not a UDP port", "udp:239.74.163.9:0": "not a UDP port",
           "udp:239.74.163.9:65536": "not a UDP port", "udp:10.1.2.3": "not a multicast group",
           "udp:239.74.163": "not an IPv4 address"}


def test_the_c_client_opens_the_loopback_buses_evsil_names(probe, netns):
    """`--bus udp:G:P@127.0.0.1` is a bus evsil takes and passes on as EVSIL_BUS; the C client refused any
    `@ADDR`, so the program exited before it appeared on the bus."""
    for url in URL_OK:
        got = probe("open", url)
        assert got.startswith("ok udp:") and got.endswith("via 127.0.0.1"), (url, got)
    assert probe("open", "udp:239.74.163.9:43199@127.0.0.1") == "ok udp:239.74.163.9:43199 via 127.0.0.1"
    assert probe("open", "udp::43199") == "ok udp:239.74.163.2:43199 via 127.0.0.1", "the default group"
    for url, why in URL_BAD.items():
        got = probe("open", url)
        assert got.startswith(f"error udp:") and why in got, (url, got)


def test_the_python_client_opens_the_loopback_buses_evsil_names():
    assert client.bus_to_open("udp:239.74.163.9:43199@127.0.0.1") == "udp:239.74.163.9:43199"
    assert client.bus_to_open("udp:@127.0.0.1") == "udp:239.74.163.2"
    assert client.bus_to_open("udp:239.74.163.9:43199") == "udp:239.74.163.9:43199"
    assert client.bus_to_open("socketcan:vcan0") == "socketcan:vcan0"
    for url in ("udp:239.74.163.9:43199@10.1.2.3", "udp:239.74.163.9:43199@eth0"):
        with pytest.raises(ValueError, match=URL_BAD[url]):
            client.bus_to_open(url)


@pytest.mark.parametrize("vcu", ["c", "py"])
def test_both_examples_run_on_a_bus_named_at_127_0_0_1(netns, tmp_path, vcu):
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "examples" / "vcu-c")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    prog = "examples/vcu-c/vcu" if vcu == "c" else f"{sys.executable} examples/vcu-python/vcu.py"
    out = tmp_path / "at"
    r = subprocess.run([str(ROOT / "target/release/evsil"), "run", "nedc", "--set", "duration=3", "--bus",
                        "udp:239.74.163.9:43199@127.0.0.1", "--out", str(out), "--quiet", "--vcu", prog],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr + (out / "vcu.log").read_text()
    assert json.loads((out / "vcu.json").read_text())["exit_reason"] == "scenario end"
