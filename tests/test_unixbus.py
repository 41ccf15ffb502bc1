"""The ``unix_datagram`` python-can interface: a bus between processes of one
machine. Broadcast to every other node, never to itself; nodes found when
they join and forgotten when they go; a full receive queue loses frames
(counted) instead of blocking the sender."""

import os
import socket
import stat
import subprocess
import sys
import time

import can
import pytest

from cpsmc.hal.can.cart import open_bus
from cpsmc.hal.can.unixbus import UnixDatagramBus, bus_root, channel_dir


@pytest.fixture
def channel(tmp_path_factory):
    # A short absolute path: a socket address holds at most 107 bytes.
    path = f"/tmp/cpsmc-test-{os.getpid()}-{time.monotonic_ns()}"
    yield path
    for name in os.listdir(path) if os.path.isdir(path) else []:
        os.unlink(os.path.join(path, name))
    if os.path.isdir(path):
        os.rmdir(path)


def _frame(i, **kw):
    return can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8), is_extended_id=False, **kw)


def test_python_can_finds_the_interface_by_name(channel):
    with can.Bus(interface="unix_datagram", channel=channel) as a, open_bus("unix_datagram", channel) as b:
        assert isinstance(a, UnixDatagramBus) and isinstance(b, UnixDatagramBus)


def test_every_other_node_gets_each_frame_once_and_in_order(channel):
    a, b, c = (UnixDatagramBus(channel) for _ in range(3))
    try:
        for i in range(5):
            a.send(_frame(i))
        for bus in (b, c):
            got = [bus.recv(1.0) for _ in range(5)]
            assert [m.arbitration_id for m in got] == [0x100 + i for i in range(5)]
            assert all(m.data == bytes([i] * 8) and not m.is_extended_id for i, m in enumerate(got))
            assert bus.recv(0.0) is None
        assert a.recv(0.05) is None  # no node hears itself
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_flags_and_lengths_survive_the_trip(channel):
    with UnixDatagramBus(channel) as a, UnixDatagramBus(channel) as b:
        sent = [can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02", is_extended_id=True),
                can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=3, is_extended_id=False),
                can.Message(arbitration_id=0x10, data=b"", is_extended_id=False)]
        for msg in sent:
            a.send(msg)
        for msg in sent:
            got = b.recv(1.0)
            assert got.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


def test_recv_waits_at_most_its_timeout(channel):
    with UnixDatagramBus(channel) as a:
        t = time.perf_counter()
        assert a.recv(0.05) is None
        assert 0.04 < time.perf_counter() - t < 1.0


def test_a_link_polled_past_its_deadline_does_not_wait_nor_fail(channel):
    """A deadline passed between the check and the call gives a negative timeout,
    which select() refuses (a HIL bring-up on a loaded core once ended 'error'
    so): the link's poll waits not at all and still takes what is there."""
    from cpsmc.hal.can.cart import CanLink
    from cpsmc.hal.can.protocol import CartProtocol

    with UnixDatagramBus(channel) as a, UnixDatagramBus(channel) as b:
        link = CanLink(b, CartProtocol())
        assert link.poll(-0.001) == []
        a.send(CartProtocol().encode("HeartbeatCart", State=1, UptimeMs=5, SaturatedSamples=0))
        time.sleep(0.05)
        assert link.poll(-0.001) == ["HeartbeatCart"]


def test_a_node_that_joins_later_is_found_and_one_that_leaves_is_forgotten(channel):
    a = UnixDatagramBus(channel, rescan_s=0.02)
    try:
        a.send(_frame(0))  # nobody there: nothing to do, no error
        b = UnixDatagramBus(channel)
        time.sleep(0.03)
        a.send(_frame(1))
        assert b.recv(1.0).arbitration_id == 0x101
        b.shutdown()
        assert sorted(os.listdir(channel)) == [a.path.name]  # b's socket is gone
        a.send(_frame(2))  # to nobody again
    finally:
        a.shutdown()
    assert os.listdir(channel) == []


def test_a_crashed_nodes_socket_is_cleaned_up(channel):
    a = UnixDatagramBus(channel, rescan_s=0.0)
    code = ("import sys, os; from cpsmc.hal.can.unixbus import UnixDatagramBus; "
            f"b = UnixDatagramBus({channel!r}); os._exit(0)")  # exits without shutdown
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    try:
        assert len(os.listdir(channel)) == 2
        a.send(_frame(0))  # nobody listens on the dead node's socket: it is removed
        assert os.listdir(channel) == [a.path.name]
    finally:
        a.shutdown()


def test_a_full_receive_queue_loses_frames_without_blocking_the_sender(channel):
    with UnixDatagramBus(channel) as a, UnixDatagramBus(channel) as b:
        t = time.perf_counter()
        for i in range(2000):
            a.send(_frame(i % 8))
        assert time.perf_counter() - t < 5.0
        received = 0
        while b.recv(0.0) is not None:
            received += 1
        assert a.dropped > 0 and received + a.dropped == 2000


def test_bad_channels_fail_with_one_line():
    with pytest.raises(can.CanInitializationError, match="too long"):
        UnixDatagramBus("/tmp/" + "x" * 120)
    with pytest.raises(can.CanInitializationError, match="channel"):
        UnixDatagramBus("")


def test_a_name_is_a_private_directory_of_this_user():
    path = channel_dir(f"name-{os.getpid()}")
    try:
        assert path.is_dir() and path.parent == bus_root()
        for d in (path, path.parent):
            st = os.stat(d)
            assert st.st_uid == os.geteuid() and stat.S_IMODE(st.st_mode) == 0o700
    finally:
        path.rmdir()


def test_names_cannot_leave_the_bus_directory():
    for bad in ("../../../etc/x", "a/b", ".hidden", "..", "x" * 80):
        with pytest.raises(can.CanInitializationError, match="must be an absolute directory or a name"):
            UnixDatagramBus(bad)


def test_a_directory_others_may_write_or_own_is_refused(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # pre-created by someone, writable by all
    with pytest.raises(can.CanInitializationError, match="writable by group or others"):
        UnixDatagramBus(str(shared))
    if os.geteuid() != 0:
        pytest.skip("chown to another user needs root")
    foreign = tmp_path / "foreign"
    foreign.mkdir(mode=0o700)
    os.chown(foreign, 65534, 65534)  # nobody
    with pytest.raises(can.CanInitializationError, match="belongs to uid 65534"):
        UnixDatagramBus(str(foreign))


def test_sockets_are_owner_only_and_foreign_sockets_get_no_frames(tmp_path):
    channel = str(tmp_path / "bus")
    with UnixDatagramBus(channel) as a:
        assert stat.S_IMODE(os.stat(a.path).st_mode) == 0o600
        if os.geteuid() != 0:
            return
        spy = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        spy_path = os.path.join(channel, "spy.sock")
        spy.bind(spy_path)
        os.chown(spy_path, 65534, 65534)  # another user's socket, placed in the channel
        spy.setblocking(False)
        try:
            a._rescan()
            a.send(_frame(1))
            with pytest.raises(BlockingIOError):
                spy.recv(128)
        finally:
            spy.close()
