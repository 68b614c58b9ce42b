"""MAVLink 2 over UDP for every process: one socket, the project dialect, batched sends.

Several messages of one cycle go out in one datagram (MAVLink frames are self-delimiting), so a
lockstep step costs one `sendto` per direction.

The receive path is the edge of every link: a datagram longer than `max_frames` frames is
dropped before parsing (parsing 64 KB of noise cost 24-69 ms, enough to stop a 1 kHz loop); an
endpoint with a `peer` reads only that address and its system/component ids; with a signing key
(MAVLink 2 signing) only correctly signed frames with a fresh timestamp are accepted. Each drop
is counted in `dropped`.
"""
from __future__ import annotations

import hashlib
import os
import select
import socket
import time
from pathlib import Path
from typing import Iterable, Iterator

from .mavlink import incline_landing as dialect
from .ports import HOST, bind_udp

Address = tuple[str, int]

FRAME_MAX = 280            # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature bytes
MAX_FRAMES = 8             # the most frames of one datagram any peer of this stack sends
PARSERS_MAX = 64           # senders remembered (one parser each); the oldest is forgotten
EPOCH_2015 = 1420070400    # MAVLink signing time stamps: 10 µs units since 2015-01-01 UTC
ONE_MINUTE = 6_000_000     # ... a new stream may be this far behind the receiver's clock
#: the stack's GCS and HIL links sign with the key in this file (set by `sitl up --signing-key`)
SIGNING_KEY_ENV = "SITL_SIGNING_KEY"
_SIGNED = 0x01             # incompat flag of a signed MAVLink 2 frame


def signing_now() -> int:
    return int((time.time() - EPOCH_2015) * 1e5)


class SigningKeyError(ValueError):
    pass


def load_key(path: str | Path) -> bytes:
    """A signing key file: 32 raw bytes, 64 hex digits, or a passphrase (its SHA-256, as
    MAVProxy's `signing setup` makes a key from one)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise SigningKeyError(f"cannot read the signing key {path} ({e.strerror})") from None
    if len(raw) == 32:
        return raw
    text = raw.decode(errors="replace").strip()
    if not text:
        raise SigningKeyError(f"the signing key {path} is empty")
    try:
        if len(text) == 64:
            return bytes.fromhex(text)
    except ValueError:
        pass
    return hashlib.sha256(text.encode()).digest()


def key_from_env() -> bytes | None:
    """The stack's signing key (the file named by SIGNING_KEY_ENV), or None: links unsigned."""
    path = os.environ.get(SIGNING_KEY_ENV)
    return load_key(path) if path else None


def resign(data: bytes, signing) -> bytes:
    """The frames of `data` with the signed ones given fresh time stamps and signatures by
    `signing` (the sender's `MAVLinkSigning`): a datagram sent again that the receiver would
    otherwise refuse as a replay. Unsigned frames and a truncated tail are kept as they are."""
    out, i, n = [], 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        end = i + 12 + data[i + 1]
        if not data[i + 2] & _SIGNED or end + 13 > n:
            out.append(data[i:end])
            i = end
            continue
        signing.timestamp = max(signing.timestamp, signing_now())
        head = data[i:end] + bytes((signing.link_id,)) + signing.timestamp.to_bytes(6, "little")
        out.append(head + hashlib.sha256(signing.secret_key + head).digest()[:6])
        signing.timestamp += 1
        i = end + 13
    out.append(data[i:])
    return b"".join(out)


class _Signed(dialect.MAVLink):
    """A parser whose signature check follows the MAVLink signing spec: the signature is
    verified first; only then is the time stamp checked (newer than the stream's last, or for
    a new stream at most a minute behind the receiver's clock) and recorded. (pymavlink
    records a stream's time stamp before checking the signature, so one forged frame with a
    late time stamp would lock the real sender out.)"""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        sig = self.signing
        h = hashlib.sha256(sig.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        stamp = tlow + (thigh << 32)
        key = (msgbuf[-13], srcSystem, srcComponent)
        last = sig.stream_timestamps.get(key)
        if last is not None:
            if stamp <= last:
                return False                          # a replay, or out of order
        elif stamp + ONE_MINUTE < max(sig.timestamp, signing_now()):
            return False                              # a new stream from the past
        sig.stream_timestamps[key] = stamp
        sig.timestamp = max(sig.timestamp, stamp)
        return True


class MavUdp:
    def __init__(self, sock: socket.socket, system: int, component: int, peer: Address | None = None,
                 peer_ids: tuple[int, int] | None = None, max_frames: int = MAX_FRAMES):
        self.sock = sock
        self.mav = dialect.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self._rx: dict[Address, dialect.MAVLink] = {}
        self.peer, self.peer_ids = peer, peer_ids
        self.max_datagram = max_frames * FRAME_MAX
        self.key: bytes | None = None
        self.rx_signing = None            # shared by every sender's parser: one set of streams
        self.frames_out = 0
        self.frames_in = 0
        self.dropped = {"oversize": 0, "stranger": 0, "ids": 0, "bad": 0, "signature": 0}

    @classmethod
    def bind(cls, port: int, system: int, component: int, what: str = "", **kw) -> "MavUdp":
        return cls(bind_udp(port, what=what), system, component, **kw)

    @classmethod
    def ephemeral(cls, system: int, component: int, **kw) -> "MavUdp":
        return cls(bind_udp(0), system, component, **kw)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def sign(self, key: bytes, link_id: int = 0) -> None:
        """Sign every frame sent and accept only correctly signed ones (MAVLink 2 signing)."""
        self.key = key
        s = self.mav.signing
        s.secret_key, s.link_id, s.sign_outgoing = key, link_id, True
        s.timestamp = signing_now()
        self.rx_signing = dialect.MAVLinkSigning()
        self.rx_signing.secret_key = key
        self.rx_signing.timestamp = signing_now()
        self._rx.clear()

    def pack(self, msgs: Iterable) -> bytes:
        mav = self.mav
        if mav.signing.sign_outgoing:          # never behind the clock (a new stream for peers)
            mav.signing.timestamp = max(mav.signing.timestamp, signing_now())
        return b"".join(m.pack(mav) for m in msgs)

    def send(self, msgs: Iterable, addr: Address) -> bytes:
        data = self.pack(msgs)
        try:
            self.sock.sendto(data, addr)
        except (ConnectionRefusedError, BlockingIOError):
            pass          # peer not (yet) listening: UDP semantics, the liveness check decides
        self.frames_out += 1
        return data

    def send_again(self, data: bytes, addr: Address) -> None:
        """`send_raw` of a datagram sent before, re-signed when the link signs (`resign`)."""
        self.send_raw(resign(data, self.mav.signing) if self.key else data, addr)

    def send_raw(self, data: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(data, addr)
        except (ConnectionRefusedError, BlockingIOError):
            pass
        self.frames_out += 1

    def wait(self, timeout: float) -> bool:
        r, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        return bool(r)

    def datagrams(self) -> Iterator[tuple[bytes, Address]]:
        """Every datagram waiting now that passes the edge: not oversized, from the peer."""
        limit = self.max_datagram
        while True:
            try:
                data, addr = self.sock.recvfrom(limit + 1)    # longer ones arrive truncated
            except (BlockingIOError, ConnectionRefusedError):
                return
            self.frames_in += 1
            if len(data) > limit:
                self.dropped["oversize"] += 1
                continue
            if self.peer is not None and addr != self.peer:
                self.dropped["stranger"] += 1
                continue
            yield data, addr

    def parser(self, addr: Address) -> dialect.MAVLink:
        parser = self._rx.get(addr)
        if parser is None:
            if len(self._rx) >= PARSERS_MAX:
                del self._rx[next(iter(self._rx))]
            parser = self._rx[addr] = (_Signed if self.key else dialect.MAVLink)(None)
            parser.robust_parsing = True
            if self.rx_signing is not None:
                parser.signing = self.rx_signing
        return parser

    def parse(self, data: bytes, addr: Address) -> list:
        """The messages of one datagram that pass the edge (ids, signature, CRC)."""
        out = []
        ids = self.peer_ids
        for m in self.parser(addr).parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self.dropped["signature" if "signature" in getattr(m, "reason", "") else "bad"] += 1
                continue
            if ids is not None and (m.get_srcSystem(), m.get_srcComponent()) != ids:
                self.dropped["ids"] += 1
                continue
            out.append(m)
        return out

    def recv(self) -> list[tuple[object, Address, bytes]]:
        """Every message waiting now: (message, sender, raw frame bytes)."""
        return [x for data, addr in self.datagrams() for x in self.recv_datagram(data, addr)]

    def recv_datagram(self, data: bytes, addr: Address) -> list[tuple[object, Address, bytes]]:
        """`recv` of one datagram that passed `datagrams`."""
        return [(m, addr, bytes(m.get_msgbuf())) for m in self.parse(data, addr)]

    def close(self) -> None:
        self.sock.close()


def local(port: int) -> Address:
    return (HOST, port)

