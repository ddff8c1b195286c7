#!/usr/bin/env python3
"""Convert CAN logs between candump (.log), Vector ASC (.asc) and BLF (.blf).

    .venv/bin/python scripts/logconv.py runs/x/bus.log runs/x/bus.asc
    .venv/bin/python scripts/logconv.py trace.blf trace.log      # then: evsil replay ecu trace.log

The format comes from each file's extension. ASC, BLF and python-can's other
formats (.csv, .trc, ...) are read and written with python-can (can.LogReader,
can.Logger); candump logs with this script's own reader and writer, which
keep what python-can's candump support drops (the DLC of remote frames, error
frames of any class with their detail bytes, timestamps that go backwards)
and write exactly what `candump -l` writes.

Kept: timestamps (absolute, to the microsecond), IDs (standard/extended),
remote and error flags, DLC and data, CAN FD flags, the channel.

Limits of the formats, not of the conversion:
  * ASC and BLF number channels (1, 2, ...): candump's "vcan0" becomes channel
    1 and comes back as "can0".
  * candump logs carry no direction; they are read as received (Rx).
  * python-can writes ASC error frames as a bare "ErrorFrame" event: the
    error class and detail bytes are lost in ASC (BLF keeps them).

ASC stores times relative to a start written with millisecond precision
("Begin Triggerblock ..."). This script starts the measurement on the whole
millisecond at or before the first frame and writes that header with three
millisecond digits (python-can 4.6 drops the leading zeros: ".20" for 20 ms,
read back as 200 ms), and reads ASC files with absolute timestamps, so
absolute times survive the round trip exactly.

Exit status: 0 converted, 1 the input could not be read or the output not
written (the output then holds the frames before the problem), 2 usage
errors.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import re
import sys
from datetime import datetime

CAN_ERR_FLAG = 0x20000000
#: (1436509052.249713) vcan0 123#DEADBEEF [R|T]
CANDUMP_LINE = re.compile(r"^\s*\((\d+)(?:\.(\d*))?\)\s+(\S+)\s+([0-9A-Fa-f]+)#(\S*)(?:\s+([RTrt]))?\s*$")


class ReadError(Exception):
    """The input stopped making sense after some frames."""

    def __init__(self, frames: int, cause: str):
        super().__init__(f"unreadable after {frames} frames: {cause}")
        self.frames = frames


def _hex_bytes(s: str) -> bytes:
    s = s.replace(".", "")
    if len(s) % 2:
        raise ValueError(f"data {s!r} is not pairs of hex digits")
    return bytes.fromhex(s)


def read_candump(path: pathlib.Path):
    """Messages of a candump log (candump -l/-L, canplayer, evsil, python-can)."""
    import can

    with path.open(encoding="utf-8", errors="strict") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            m = CANDUMP_LINE.match(line)
            if not m:
                raise ValueError(f"line {number}: {line.strip()[:80]!r} is not a candump frame")
            secs, frac, channel, ident, rest, direction = m.groups()
            frac = (frac or "").ljust(9, "0")[:9]
            timestamp = int(secs) + int(frac) / 1e9
            raw = int(ident, 16)
            extended = len(ident) > 3
            kw = dict(timestamp=timestamp, channel=channel, is_rx=(direction or "R").upper() == "R")
            try:
                if extended and raw & CAN_ERR_FLAG:
                    data = _hex_bytes(rest)
                    yield can.Message(arbitration_id=raw & 0x1FFFFFFF, is_extended_id=True, is_error_frame=True,
                                      data=data, dlc=len(data), **kw)
                elif rest.startswith("#"):
                    flags = int(rest[1], 16) if len(rest) > 1 else 0
                    data = _hex_bytes(rest[2:])
                    yield can.Message(arbitration_id=raw, is_extended_id=extended, is_fd=True, data=data,
                                      bitrate_switch=bool(flags & 1), error_state_indicator=bool(flags & 2), **kw)
                elif rest[:1] in ("R", "r"):
                    dlc_text = rest[1:].split("_")[0]
                    dlc = int(dlc_text, 16) if dlc_text else 0
                    yield can.Message(arbitration_id=raw, is_extended_id=extended, is_remote_frame=True, dlc=dlc, **kw)
                else:
                    data = _hex_bytes(rest.split("_")[0])
                    yield can.Message(arbitration_id=raw, is_extended_id=extended, data=data, **kw)
            except ValueError as e:
                raise ValueError(f"line {number}: {e}") from e


class CandumpWriter:
    """Writes what `candump -l` writes (and evsil's recorder)."""

    def __init__(self, path: pathlib.Path):
        self.file = path.open("w", encoding="utf-8")

    def on_message_received(self, msg) -> None:
        micros = round(msg.timestamp * 1e6)
        ch = msg.channel
        if ch is None or ch == "":
            ch = "vcan0"
        elif isinstance(ch, int) or (isinstance(ch, str) and ch.isdigit()):
            ch = f"can{ch}"
        ch = re.sub(r"\s+", "_", str(ch))
        if msg.is_error_frame:
            frame = f"{CAN_ERR_FLAG | (msg.arbitration_id & 0x1FFFFFFF):08X}#{bytes(msg.data).hex().upper()}"
        else:
            ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
            if msg.is_remote_frame:
                frame = f"{ident}#R{msg.dlc:X}" if msg.dlc else f"{ident}#R"
            elif msg.is_fd:
                flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
                frame = f"{ident}##{flags:X}{bytes(msg.data).hex().upper()}"
            else:
                frame = f"{ident}#{bytes(msg.data).hex().upper()}"
        self.file.write(f"({micros // 1_000_000:010d}.{micros % 1_000_000:06d}) {ch} {frame}\n")

    def stop(self) -> None:
        self.file.close()


def _asc_writer_class():
    import can

    class ExactStartASCWriter(can.ASCWriter):
        """ASCWriter with a correct header, starting on the millisecond the header can say."""

        def _format_header_datetime(self, dt: datetime) -> str:
            # Three millisecond digits (python-can writes ".20" for 20 ms).
            return f"{dt.strftime('%a %b %d %H:%M:%S')}.{dt.microsecond // 1000:03d} {dt.year}"

        def log_event(self, message, timestamp=None):  # python-can's signature
            if not self.header_written and timestamp is not None:
                start = math.floor(round(timestamp * 1e6) / 1000) / 1000
                self.started = self.last_timestamp = start
                header = self._format_header_datetime(datetime.fromtimestamp(start))
                self.file.write(f"Begin Triggerblock {header}\n")
                self.header_written = True
                super().log_event("Start of measurement")
            super().log_event(message, timestamp)

    return ExactStartASCWriter


def reader(path: pathlib.Path):
    import can

    suffix = path.suffix.lower()
    if suffix == ".log":
        return read_candump(path)
    if suffix == ".asc":
        # Absolute times: the Begin Triggerblock date plus each event's relative time.
        return can.ASCReader(str(path), relative_timestamp=False)
    return can.LogReader(str(path))


def writer(path: pathlib.Path):
    import can

    suffix = path.suffix.lower()
    if suffix == ".log":
        return CandumpWriter(path)
    if suffix == ".asc":
        return _asc_writer_class()(str(path))
    return can.Logger(str(path))


def known_suffixes() -> tuple[set[str], set[str]]:
    """The extensions this script reads and writes (empty: unknown, let python-can decide)."""
    try:
        from can.io.logger import MESSAGE_WRITERS
        from can.io.player import MESSAGE_READERS

        return set(MESSAGE_READERS) | {".log"}, set(MESSAGE_WRITERS) | {".log"}
    except ImportError:
        return set(), set()


def convert(src: pathlib.Path, dst: pathlib.Path) -> tuple[int, int, int]:
    """Copies every frame of src to dst. Returns (frames, CAN FD frames, backwards timestamps)."""
    frames = fd = backwards = 0
    last = None
    out = writer(dst)
    try:
        it = iter(reader(src))
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except (ValueError, IndexError, KeyError, TypeError, UnicodeDecodeError) as e:
                raise ReadError(frames, str(e)) from e
            if msg.is_fd:
                fd += 1
            if last is not None and msg.timestamp < last:
                backwards += 1
            last = msg.timestamp if last is None else max(last, msg.timestamp)
            out.on_message_received(msg)
            frames += 1
    finally:
        out.stop()
    return frames, fd, backwards


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="logconv.py",
        description="Convert CAN logs between candump .log, Vector .asc and .blf (python-can).",
        epilog="The format is taken from each file's extension.",
    )
    p.add_argument("input", type=pathlib.Path, help="log to read (.log, .asc, .blf, ...)")
    p.add_argument("output", type=pathlib.Path, help="log to write (.log, .asc, .blf, ...)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    a = p.parse_args(argv)
    try:
        import can  # noqa: F401
    except ImportError:
        print("logconv.py: python-can is not installed: run scripts/setup.sh and use .venv/bin/python", file=sys.stderr)
        return 2
    if not a.input.is_file():
        print(f"logconv.py: {a.input}: no such file", file=sys.stderr)
        return 2
    if a.input.resolve() == a.output.resolve():
        print("logconv.py: input and output are the same file", file=sys.stderr)
        return 2
    readable, writable = known_suffixes()
    for path, known, what in ((a.input, readable, "read"), (a.output, writable, "write")):
        if known and path.suffix.lower() not in known:
            print(
                f"logconv.py: {path}: cannot {what} {path.suffix or 'files without an extension'}"
                f" (it can {what}: {', '.join(sorted(known))})",
                file=sys.stderr,
            )
            return 2
    try:
        frames, fd, backwards = convert(a.input, a.output)
    except ReadError as e:
        print(f"logconv.py: {a.input}: {e}; {a.output} holds the {e.frames} frames before it", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"logconv.py: {a.input} -> {a.output}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"logconv.py: {e}", file=sys.stderr)
        return 1
    if not a.quiet:
        extra = []
        if fd:
            extra.append(f"{fd} CAN FD (evsil replays classic CAN only)")
        if backwards:
            extra.append(f"{backwards} with timestamps that go backwards, kept as they are")
        note = f" ({'; '.join(extra)})" if extra else ""
        print(f"logconv.py: {frames} frames converted, {a.input} -> {a.output}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
