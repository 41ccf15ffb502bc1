"""``interface=unix_datagram``: a CAN bus between the processes of one
machine, as a python-can plugin (registered under the ``can.interface``
entry point in pyproject.toml).

Every node binds a Unix datagram socket in the channel's directory; a frame
sent goes to every other socket there, one datagram per frame, as a frame on
a CAN bus reaches every other node. Unix sockets cannot leave the machine, no
relay process sits in the path, and nothing needs SocketCAN. (python-can-remote's
hub is a third process relaying every frame: a delay in every frame's path, which
a 1 kHz loop feels as missed deadlines.)

==================  ========================================================
channel             a directory: absolute, or a name (letters, digits,
                    ``_ . -``) under the user's own bus directory:
                    ``$XDG_RUNTIME_DIR/cpsmc-can/NAME``, else
                    ``/tmp/cpsmc-can-UID/NAME``
who may talk        only this user: the bus directory and each channel's
                    are created mode 0700, refused if owned by someone else
                    or writable by group or others (another user could
                    otherwise read every motor command, delete sockets or
                    plant their own); sockets are mode 0600, and sockets of
                    other owners in a channel are ignored
send                to every other node, never blocking: a node whose
                    receive queue is full misses the frame (counted in
                    :attr:`UnixDatagramBus.dropped`), as a node that is
                    busy misses a frame on a real bus
nodes               seen again every ``rescan_s`` (0.05 s), and at once
                    after a send to a node that has gone
receive time        the message's timestamp (time.time(), as SocketCAN)
==================  ========================================================

Not modelled: arbitration, bit timing, bus load, error frames.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import select
import socket
import stat
import struct
import tempfile
import time
from pathlib import Path
from typing import Any, Optional

import can

from cpsmc.common import settings

_HEADER = struct.Struct("<IBB")  # arbitration id, flags, dlc; then the data bytes
_EXTENDED, _REMOTE, _ERROR, _FD = 1, 2, 4, 8


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")


def bus_root() -> Path:
    """This user's directory of named channels."""
    runtime = settings.runtime_dir()
    if runtime and os.path.isdir(runtime) and os.stat(runtime).st_uid == os.geteuid():
        return Path(runtime) / "cpsmc-can"
    return Path(tempfile.gettempdir()) / f"cpsmc-can-{os.geteuid()}"


def _private_dir(path: Path, create: bool) -> None:
    """Make sure ``path`` is a directory of this user's that nobody else may
    write (created with mode 0700; :mod:`cpsmc.common.trust`); CanInitializationError otherwise."""
    from cpsmc.common.trust import private_dir_problem

    if create:
        try:
            path.mkdir(mode=0o700)
        except FileExistsError:
            pass
        except OSError as exc:
            raise can.CanInitializationError(f"unix_datagram: cannot create {path}: {exc}") from exc
    problem = private_dir_problem(path)
    if problem is not None:
        raise can.CanInitializationError(f"unix_datagram: {problem}: refusing a bus another user may control")


def channel_dir(channel: str, create: bool = True) -> Path:
    """The directory of a channel (created if missing), checked to be this
    user's alone (see the module table)."""
    if os.path.isabs(channel):
        path = Path(channel)
        if create:
            path.parent.mkdir(parents=True, exist_ok=True)
    else:
        if not _NAME.fullmatch(channel):
            raise can.CanInitializationError(
                f"unix_datagram: channel {channel!r} must be an absolute directory or a name of letters, "
                "digits, '_', '.', '-' (no '/', not starting with '.')")
        root = bus_root()
        _private_dir(root, create)
        path = root / channel
    _private_dir(path, create)
    return path


def pack(msg: can.Message) -> bytes:
    flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
             | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0))
    return _HEADER.pack(msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def unpack(datagram: bytes, channel: str) -> can.Message:
    arbitration_id, flags, dlc = _HEADER.unpack_from(datagram)
    return can.Message(timestamp=time.time(), arbitration_id=arbitration_id,
                       is_extended_id=bool(flags & _EXTENDED), is_remote_frame=bool(flags & _REMOTE),
                       is_error_frame=bool(flags & _ERROR), is_fd=bool(flags & _FD), dlc=dlc,
                       data=datagram[_HEADER.size:], channel=channel, is_rx=True)


class UnixDatagramBus(can.BusABC):
    """One node on a machine-local bus (see the module docstring)."""

    def __init__(self, channel: str = "cpsmc", rescan_s: float = 0.05, **kwargs: Any) -> None:
        if not isinstance(channel, str) or not channel:
            raise can.CanInitializationError("unix_datagram: the channel must be a directory or a name")
        self.directory = channel_dir(channel, create=False)
        # This node's socket: the process, and a random part for each of its nodes.
        self.path = self.directory / f"{os.getpid()}-{secrets.token_hex(4)}.sock"
        if len(os.fsencode(self.path)) > 107:  # sockaddr_un's limit
            raise can.CanInitializationError(f"unix_datagram: socket path too long: {self.path}")
        channel_dir(channel)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._sock.bind(str(self.path))
            os.chmod(self.path, 0o600)  # owner only (the directory is 0700 as well)
        except OSError as exc:
            self._sock.close()
            raise can.CanInitializationError(f"unix_datagram: cannot bind {self.path}: {exc}") from exc
        self._sock.setblocking(False)
        self.rescan_s = rescan_s
        self._peers: list[str] = []
        self._scanned_at = -float("inf")
        self.dropped = 0
        self.channel_info = f"Unix datagram bus {self.directory}"
        self._channel = channel
        super().__init__(channel=channel, **kwargs)

    def _rescan(self) -> None:
        own = self.path.name
        try:
            names = os.listdir(self.directory)
        except FileNotFoundError:  # the channel's directory was removed: nobody else is there
            names = []
        uid = os.geteuid()
        peers = []
        for name in names:
            if not name.endswith(".sock") or name == own:
                continue
            try:
                st = os.lstat(self.directory / name)
            except OSError:
                continue
            if stat.S_ISSOCK(st.st_mode) and st.st_uid == uid:  # never send to another user's socket
                peers.append(str(self.directory / name))
        self._peers = peers
        self._scanned_at = time.monotonic()

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        if time.monotonic() - self._scanned_at > self.rescan_s:
            self._rescan()
        datagram = pack(msg)
        gone = False
        for peer in self._peers:
            try:
                self._sock.sendto(datagram, peer)
            except BlockingIOError:
                self.dropped += 1  # that node's queue is full: it misses this frame
            except OSError as exc:
                if exc.errno not in (errno.ECONNREFUSED, errno.ENOENT):
                    raise can.CanOperationError(f"unix_datagram: send to {peer}: {exc}") from exc
                gone = True  # that node has shut down
                if exc.errno == errno.ECONNREFUSED:
                    try:
                        os.unlink(peer)  # a socket nobody listens on: a crashed node's
                    except OSError:
                        pass
        if gone:
            self._rescan()

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        try:
            return unpack(self._sock.recv(128), self._channel), False
        except BlockingIOError:
            if timeout == 0:
                return None, False
        ready, _, _ = select.select([self._sock], [], [], timeout)
        if not ready:
            return None, False
        try:
            return unpack(self._sock.recv(128), self._channel), False
        except BlockingIOError:
            return None, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass
