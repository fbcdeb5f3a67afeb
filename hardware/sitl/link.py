"""UDP I/O of the test vehicle: the MAVLink link (pymavlink framing), stream rates, LiDAR packets.

`MavlinkLink` is PX4 SITL's onboard link: one UDP socket bound to a local port (PX4: 14580) that
sends to the client's port (PX4: 127.0.0.1:14540) and reads the client's replies on the same
socket; like PX4 it then answers the address the first valid MAVLink datagram came from.
Every datagram is parsed on its own (UDP carries whole messages), so garbage cannot corrupt the
next one; garbage, bad CRCs and truncated messages are dropped and counted.

`MessageRates` holds one interval per streamed message id (MAV_CMD_SET_MESSAGE_INTERVAL changes
them); `LidarStreamer` sends a rotation's VLP-16 packets spread over the rotation, each on the
first call after its timestamp.
"""

from __future__ import annotations

import errno
import select
import socket
from collections import deque
from collections.abc import Iterator

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

SYSTEM_ID = 1  # PX4 MAV_SYS_ID default
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
MAX_DATAGRAM = 65535
_RECV_BURST = 256  # datagrams read per `receive` call at most (the loop calls it again)


class MavlinkLink:
    """A UDP MAVLink 2 endpoint with sysid 1 / compid 1 (the autopilot).

    bind: (host, port) of the local socket (port 0: any free port). target: (host, port) the
    telemetry goes to until a client talks; follow_sender: then answer where its datagrams come
    from (PX4 behaviour). Counters: datagrams_received, messages_received, malformed_datagrams,
    unknown_messages, messages_sent, send_errors.
    """

    def __init__(
        self,
        bind: tuple[str, int],
        target: tuple[str, int],
        follow_sender: bool = True,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise OSError(f"cannot bind MAVLink UDP {bind[0]}:{bind[1]}: {exc.strerror}") from exc
        self.sock.setblocking(False)
        self.target = (socket.gethostbyname(target[0]), int(target[1]))
        self.follow_sender = follow_sender
        self.peer: tuple[str, int] | None = None  # the client's address once it has talked
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.datagrams_received = 0
        self.messages_received = 0
        self.malformed_datagrams = 0
        self.unknown_messages = 0
        self.messages_sent = 0
        self.send_errors = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) the socket is bound to."""
        host, port = self.sock.getsockname()[:2]
        return host, int(port)

    @property
    def destination(self) -> tuple[str, int]:
        """Where telemetry goes now: the client's address once known, else the target."""
        return self.peer if (self.follow_sender and self.peer is not None) else self.target

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack `msg` (sequence number, CRC) and send it; socket errors are counted, not raised."""
        data = msg.pack(self.mav)
        try:
            self.sock.sendto(data, self.destination)
            self.messages_sent += 1
        except OSError:
            self.send_errors += 1  # nobody listening (ICMP refused) or a full buffer

    def wait(self, timeout: float) -> None:
        """Block until a datagram is readable or `timeout` s have passed."""
        if timeout > 0.0:
            select.select([self.sock], [], [], timeout)

    def receive(self) -> Iterator[mavlink.MAVLink_message]:
        """Yield the valid messages of every datagram waiting on the socket (non-blocking)."""
        for _ in range(_RECV_BURST):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                    continue  # an earlier send hit a closed port: not an input
                raise
            self.datagrams_received += 1
            messages = self._parse(data)
            if messages is None:
                self.malformed_datagrams += 1
                continue
            if messages and self.peer is None:
                self.peer = (addr[0], int(addr[1]))
            yield from messages

    def _parse(self, data: bytes) -> list[mavlink.MAVLink_message] | None:
        """The messages of one datagram, or None if any part of it is not valid MAVLink."""
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        try:
            parsed = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 (pymavlink raises many types on garbage)
            return None
        good = []
        bad = parser.buf_len() > 0  # a truncated message left over
        for msg in parsed:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                bad = True
            elif kind.startswith("UNKNOWN"):
                self.unknown_messages += 1
            else:
                good.append(msg)
        if bad and not good:
            return None
        if bad:
            self.malformed_datagrams += 1  # keep the valid messages, count the garbage
        self.messages_received += len(good)
        return good

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class MessageRates:
    """Streamed message ids -> send interval (s); due() says which to send now.

    defaults: {msg_id: rate Hz}. set_interval follows MAV_CMD_SET_MESSAGE_INTERVAL: interval_us
    -1 stops the stream, 0 restores the default, > 0 sets it. Ids not in defaults are refused.
    """

    def __init__(self, defaults: dict[int, float]) -> None:
        self.defaults = {int(k): 1.0 / v for k, v in defaults.items()}
        self.interval: dict[int, float | None] = dict(self.defaults)
        self._next: dict[int, float] = dict.fromkeys(self.defaults, 0.0)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """Apply a SET_MESSAGE_INTERVAL request; False if the message is not streamed here."""
        msg_id = int(msg_id)
        if msg_id not in self.defaults:
            return False
        if interval_us < 0:
            self.interval[msg_id] = None
        elif interval_us == 0:
            self.interval[msg_id] = self.defaults[msg_id]
        else:
            self.interval[msg_id] = max(1e-3, float(interval_us) * 1e-6)
        self._next[msg_id] = 0.0
        return True

    def interval_us(self, msg_id: int) -> int:
        """Current interval in us for MESSAGE_INTERVAL (-1 stopped, 0 not streamed here)."""
        if int(msg_id) not in self.defaults:
            return 0
        value = self.interval[int(msg_id)]
        return -1 if value is None else int(round(value * 1e6))

    def due(self, t: float) -> list[int]:
        """Ids whose next send time has come at time t (s); each is rescheduled."""
        out = []
        for msg_id, interval in self.interval.items():
            if interval is None or t < self._next[msg_id]:
                continue
            out.append(msg_id)
            nxt = self._next[msg_id] + interval
            self._next[msg_id] = nxt if nxt > t else t + interval  # no bursts after a stall
        return out


class LidarStreamer:
    """Sends LiDAR datagrams to (host, port) at their scheduled times.

    queue(packets, t_first, interval): packet j is due at t_first + j * interval (s, vehicle
    clock). pump(t) sends what is due; `garble` replaces each datagram with random bytes of a
    random length 1..1500 from `rng`. Counters: packets_sent, garbage_sent, send_errors.
    """

    def __init__(self, target: tuple[str, int], rng: np.random.Generator) -> None:
        self.target = (socket.gethostbyname(target[0]), int(target[1]))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.rng = rng
        self._pending: deque[tuple[float, bytes]] = deque()
        self.packets_sent = 0
        self.garbage_sent = 0
        self.send_errors = 0

    def queue(self, packets: list[bytes], t_first: float, interval: float) -> None:
        """Schedule a rotation's packets; an unsent older rotation is dropped (sensor overrun)."""
        self._pending.clear()
        for j, pkt in enumerate(packets):
            self._pending.append((t_first + j * interval, pkt))

    def pump(self, t: float, enabled: bool = True, garble: bool = False) -> None:
        """Send every packet due at time t; with enabled False they are discarded unsent."""
        while self._pending and self._pending[0][0] <= t:
            _, pkt = self._pending.popleft()
            if not enabled:
                continue
            if garble:
                n = int(self.rng.integers(1, 1501))
                pkt = self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            try:
                self.sock.sendto(pkt, self.target)
            except OSError:
                self.send_errors += 1
                continue
            if garble:
                self.garbage_sent += 1
            else:
                self.packets_sent += 1

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()
