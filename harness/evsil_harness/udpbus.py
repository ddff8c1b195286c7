"""Buses by evsil URL, and a python-can UDP bus that does not hear itself.

``open_bus(url)`` gives a python-can :class:`can.BusABC` for the URLs evsil
takes: ``udp`` (239.74.163.2:43113), ``udp:GROUP`` / ``udp:GROUP:PORT`` (on
loopback) and ``socketcan:IFACE``. ``udp+batch...`` (several frames per
datagram, evsil's processes only) is refused with the URL to use instead.

Why not python-can's own ``udp_multicast`` for UDP: it receives its own
datagrams (multicast loop) and every python-can socket sends from the group
port, so a process that both listens and sends (a gateway, a spoofer that
follows the real counter) would read back what it sent. :class:`EvsilUdpBus`
does what the Rust transport does (``dbc/bus/src/udp/``): one socket receives
(bound to the group's port, joined on loopback only, kernel receive times),
another sends (bound to 127.0.0.1 with an ephemeral port, TTL 0, never joins);
datagrams from that sender's address are our own echoes and are dropped. The
wire format is python-can's (``pack_message``/``unpack_message``), so every
python-can and evsil peer on the group understands it.

Loopback only, TTL 0: nothing can leave the host. Run it inside
``scripts/netns-run`` like every UDP peer of the bench.
"""

from __future__ import annotations

import copy
import dataclasses
import ipaddress
import math
import os
import select
import socket
import struct
import threading
import time

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

#: evsil's (and this harness's) default UDP bus: python-can's IPv4 example group.
DEFAULT_GROUP = "239.74.163.2"
DEFAULT_PORT = 43113

SO_TIMESTAMPNS = 35  # Linux
IP_MULTICAST_ALL = 49  # Linux: deliver only the groups this socket joined
_TIMESPEC = struct.Struct("@qq")
_MAX_DATAGRAM = 4096


@dataclasses.dataclass(frozen=True)
class BusUrl:
    """A parsed evsil bus URL."""

    kind: str  # "udp" or "socketcan"
    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    iface: str = ""

    def __str__(self) -> str:
        if self.kind == "socketcan":
            return f"socketcan:{self.iface}"
        return f"udp:{self.group}:{self.port}"


def parse_url(url: str) -> BusUrl:
    """``udp``, ``udp:GROUP``, ``udp:GROUP:PORT`` or ``socketcan:IFACE``; anything else is a ValueError."""
    if url == "udp":
        return BusUrl("udp")
    if url.startswith("udp:"):
        rest = url[4:]
        if "@" in rest:
            raise ValueError(f"{url}: the harness only opens UDP buses on loopback (no @IFACE_ADDR)")
        group, _, port = rest.partition(":")
        try:
            addr = ipaddress.IPv4Address(group)
        except ValueError:
            raise ValueError(f"{url}: {group!r} is not an IPv4 address") from None
        if not addr.is_multicast:
            raise ValueError(f"{url}: {group} is not a multicast group (224.0.0.0/4)")
        try:
            p = int(port) if port else DEFAULT_PORT
        except ValueError:
            raise ValueError(f"{url}: port {port!r} is not a number") from None
        if not 0 < p < 65536:
            raise ValueError(f"{url}: port {p} is out of range")
        return BusUrl("udp", group, p)
    if url == "udp+batch" or url.startswith("udp+batch:"):
        instead = "udp" + url[len("udp+batch") :].partition("@")[0]
        raise ValueError(
            f"{url}: python-can cannot read a batched bus (several frames per datagram); run the bench "
            f"on {instead} (one frame per datagram) for python-can scripts"
        )
    if url.startswith("socketcan:") and len(url) > len("socketcan:"):
        return BusUrl("socketcan", iface=url[len("socketcan:") :])
    raise ValueError(f"{url}: not a bus URL the harness opens (udp, udp:GROUP:PORT, socketcan:IFACE)")


def open_bus(url: str, **kwargs) -> can.BusABC:
    """A python-can bus for an evsil bus URL (see the module doc)."""
    u = parse_url(url)
    if u.kind == "socketcan":
        return can.Bus(interface="socketcan", channel=u.iface, **kwargs)
    return EvsilUdpBus(u.group, u.port, **kwargs)


class EvsilUdpBus(can.BusABC):
    """CAN over UDP multicast on loopback, python-can's wire format, own echoes dropped.

    ``recv()`` returns messages stamped with the kernel's receive time
    (``SO_TIMESTAMPNS``, seconds since the epoch, as evsil's recorder writes).
    """

    def __init__(
        self,
        channel: str = DEFAULT_GROUP,
        port: int = DEFAULT_PORT,
        *,
        receive_buffer: int = 4 << 20,
        can_filters=None,
        **kwargs,
    ):
        if ":" in str(channel):
            channel, _, p = str(channel).partition(":")
            port = int(p)
        self.group = str(channel)
        self.port = int(port)
        self.channel_info = f"evsil udp {self.group}:{self.port} on loopback"
        lo = socket.inet_aton("127.0.0.1")

        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:
                rx.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            except OSError:
                pass
            for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
                try:
                    rx.setsockopt(socket.SOL_SOCKET, opt, receive_buffer)
                    break
                except OSError:
                    continue
            rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            rx.bind((self.group, self.port))
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(self.group) + lo)
            rx.setblocking(False)

            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            tx.bind(("127.0.0.1", 0))
        except OSError as e:
            rx.close()
            raise can.CanInitializationError(
                f"cannot open udp:{self.group}:{self.port} on loopback ({e}); "
                "inside scripts/netns-run loopback has multicast on and 224.0.0.0/4 routed to it"
            ) from e
        self._rx = rx
        self._tx = tx
        self._own = tx.getsockname()
        self._dest = (self.group, self.port)
        self._channel = f"{self.group}:{self.port}"
        self._cmsg = socket.CMSG_SPACE(_TIMESPEC.size)
        #: Datagrams dropped as our own echoes / as not decodable.
        self.own_echoes = 0
        self.malformed = 0
        # The stamp on the last message sent, s since the epoch, and who may send (see send).
        self._last_stamp = 0.0
        self._send_lock = threading.Lock()
        super().__init__(channel=f"{self.group}:{self.port}", can_filters=can_filters, **kwargs)

    # -- receive ---------------------------------------------------------------------------------
    def recv_raw(self) -> tuple[bytes, float] | None:
        """One queued datagram from a peer and its kernel receive time, or None (never waits)."""
        while True:
            try:
                data, anc, _flags, addr = self._rx.recvmsg(_MAX_DATAGRAM, self._cmsg)
            except (BlockingIOError, InterruptedError):
                return None
            if addr == self._own:
                self.own_echoes += 1
                continue
            ts = None
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    ts = sec + nsec * 1e-9
            return data, ts if ts is not None else time.time()

    def _recv_internal(self, timeout: float | None):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            got = self.recv_raw()
            if got is not None:
                data, ts = got
                try:
                    msg = unpack_message(data, replace={"timestamp": ts, "channel": self._channel}, check=False)
                except Exception:  # noqa: BLE001 - anything undecodable on the wire is counted, not raised
                    self.malformed += 1
                    continue
                return msg, False
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            try:
                select.select([self._rx], [], [], left)
            except InterruptedError:
                pass

    # -- send ------------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        # The stamp tells receivers the order sent: evsil's nodes and recorder put a tick's frames
        # back into it when the kernel delivers them out of order (docs/protocol.md). A message's
        # own timestamp is kept only when it is later than the last one sent (a log replayed with
        # its times); an unstamped one, or one that would go back (a received message sent on
        # with its receive time), gets the wall-clock time, at least 1 us after the last. The
        # caller's message is never changed (a copy is stamped). The lock keeps stamps and sends
        # in one order when several threads send (periodic senders).
        with self._send_lock:
            own = msg.timestamp
            if not (isinstance(own, (int, float)) and math.isfinite(own) and own > self._last_stamp):
                msg = copy.copy(msg)
                msg.timestamp = max(time.time(), self._last_stamp + 1e-6)
            self._last_stamp = msg.timestamp
            self.send_raw(pack_message(msg))

    def send_raw(self, datagram: bytes) -> None:
        """Sends an already packed datagram (a gateway forwards them unchanged)."""
        try:
            self._tx.sendto(datagram, self._dest)
        except BlockingIOError as e:
            raise can.CanOperationError(f"udp:{self.group}:{self.port}: send buffer full") from e
        except OSError as e:
            raise can.CanOperationError(f"udp:{self.group}:{self.port}: send failed: {e}") from e

    def fileno(self) -> int:
        return self._rx.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        for s in (self._rx, self._tx):
            try:
                s.close()
            except OSError:
                pass


def in_private_netns() -> bool:
    """True when loopback is the only network interface (as inside scripts/netns-run)."""
    try:
        return sorted(n for _, n in socket.if_nameindex()) == ["lo"]
    except OSError:
        return False


def socketcan_available(iface: str) -> bool:
    """True when the SocketCAN interface exists here."""
    return os.path.exists(f"/sys/class/net/{iface}")
