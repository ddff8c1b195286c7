#!/usr/bin/env python3
"""Convert CAN logs between candump (.log), Vector ASC (.asc) and BLF (.blf).

    .venv/bin/python scripts/logconv.py runs/x/bus.log runs/x/bus.asc
    .venv/bin/python scripts/logconv.py trace.blf trace.log      # then: evsil replay ecu trace.log

python-can picks the reader and writer from the file extensions (can.LogReader,
can.Logger), so its other formats (.csv, .trc, .mf4 with asammdf, ...) work too.
Kept: timestamps (absolute, to the microsecond), IDs (standard/extended),
remote and error flags, DLC and data, direction, the channel number.

Limits of the formats, not of the conversion:
  * ASC and BLF number channels (1, 2, ...): candump's "vcan0" becomes channel 1
    and comes back as "can0".
  * candump logs carry no direction; python-can reads them as received (Rx).
  * python-can writes every candump error frame with the bus-error class
    (20000080#...); the error details in the data bytes are kept.
  * python-can's candump writer does not let timestamps go backwards: such a
    frame gets the previous frame's time. The number of frames so adjusted
    is reported.

ASC stores times relative to a start written with millisecond precision
("Begin Triggerblock ..."); this script starts the measurement on the whole
millisecond at or before the first frame, so absolute times survive the round
trip exactly, and reads ASC files with absolute timestamps.

Exit status: 0 converted, 1 the input could not be read or the output not
written, 2 usage errors.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
from datetime import datetime


def _asc_writer_class():
    import can

    class ExactStartASCWriter(can.ASCWriter):
        """ASCWriter whose measurement starts on the millisecond its header can say."""

        def log_event(self, message, timestamp=None):  # noqa: D401 (python-can's signature)
            if not self.header_written and timestamp is not None:
                start = math.floor(timestamp * 1000) / 1000
                self.started = self.last_timestamp = start
                header = self._format_header_datetime(datetime.fromtimestamp(start))
                self.file.write(f"Begin Triggerblock {header}\n")
                self.header_written = True
                super().log_event("Start of measurement")
            super().log_event(message, timestamp)

    return ExactStartASCWriter


def reader(path: pathlib.Path):
    import can

    if path.suffix.lower() == ".asc":
        # Absolute times: the Begin Triggerblock date plus the relative time of each event.
        return can.ASCReader(str(path), relative_timestamp=False)
    return can.LogReader(str(path))


def writer(path: pathlib.Path):
    import can

    if path.suffix.lower() == ".asc":
        return _asc_writer_class()(str(path))
    return can.Logger(str(path))


class ReadError(Exception):
    """The input stopped making sense after some frames."""

    def __init__(self, frames: int, cause: Exception):
        super().__init__(f"unreadable after {frames} frames: {cause}")
        self.frames = frames


def known_suffixes() -> tuple[set[str], set[str]]:
    """The extensions python-can reads and writes (empty sets: unknown, let python-can decide)."""
    try:
        from can.io.logger import MESSAGE_WRITERS
        from can.io.player import MESSAGE_READERS

        return set(MESSAGE_READERS), set(MESSAGE_WRITERS)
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
            except (ValueError, IndexError, KeyError, TypeError) as e:
                raise ReadError(frames, e) from e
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
                f"logconv.py: {path}: python-can cannot {what} {path.suffix or 'files without an extension'}"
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
            extra.append(f"{backwards} with timestamps that go backwards")
        note = f" ({'; '.join(extra)})" if extra else ""
        print(f"logconv.py: {frames} frames converted, {a.input} -> {a.output}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
