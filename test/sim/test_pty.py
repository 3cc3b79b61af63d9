"""Emulated serial ports: real ptys at symlinks, opened by the real driver stack."""

from __future__ import annotations

from pathlib import Path
import time

import pytest

from softgrip_ros.devices.link import Backoff, DeviceLink, LinkState
from softgrip_ros.devices.ports import default_run_dir
from softgrip_ros.devices.transport import SerialPort
from softgrip_ros.errors import ConfigError
from softgrip_ros.sim.pty import PtyPort

from support.waiting import wait_for


def test_every_byte_value_passes_unchanged_both_ways(tmp_path):
    port = PtyPort(tmp_path, 'ttyCELLS')
    host = SerialPort(str(port.path), 115200, timeout=0.05)
    try:
        payload = bytes(range(256)) * 4
        assert port.write(payload) == len(payload)
        received = b''
        while len(received) < len(payload):
            chunk = host.read(512)
            assert chunk, 'the host saw fewer bytes than were sent'
            received += chunk
        assert received == payload  # no CR/LF translation, no flow control
        assert port.read() == b''    # and no echo of the device's own bytes
    finally:
        host.close()
        port.close()


def test_host_to_device_bytes_arrive_whole(tmp_path):
    port = PtyPort(tmp_path, 'ttyMOTORS')
    host = SerialPort(str(port.path), 115200, timeout=0.05)
    try:
        host.write(bytes(range(256)))
        got = b''
        deadline = time.monotonic() + 5
        while len(got) < 256 and time.monotonic() < deadline:
            got += port.read()
        assert got == bytes(range(256))
    finally:
        host.close()
        port.close()


def test_unplug_and_replug_reach_the_driver_as_a_usb_cable_would(tmp_path):
    port = PtyPort(tmp_path, 'ttyIMU')
    inits = []
    link = DeviceLink(lambda: SerialPort(str(port.path), 460800, timeout=0.05),
                      initialise=inits.append, backoff=Backoff(0.02, 2.0, 0.1))
    try:
        assert link.ensure_open()
        port.write(b'hello')
        assert wait_for(lambda: link.read(64) == b'hello')
        port.unplug()
        assert not port.path.exists()
        assert wait_for(lambda: (link.read(64), link.state)[1] is LinkState.DISCONNECTED)
        port.plug()
        assert wait_for(lambda: (link.read(64), link.state)[1] is LinkState.CONNECTED)
        assert len(inits) == 2
        port.write(b'again')
        assert wait_for(lambda: link.read(64) == b'again')
    finally:
        link.close()
        port.close()


def test_writes_without_a_reader_never_block(tmp_path):
    port = PtyPort(tmp_path, 'ttyNOBODY')
    try:
        sent = sum(port.write(b'x' * 4096) for _ in range(64))
        assert sent < 64 * 4096 and port.dropped_bytes == 64 * 4096 - sent
    finally:
        port.close()


def test_names_and_run_dir(tmp_path, monkeypatch):
    with pytest.raises(ConfigError):
        PtyPort(tmp_path, '../escape')
    monkeypatch.setenv('XDG_RUNTIME_DIR', str(tmp_path))
    assert default_run_dir() == tmp_path / 'softgrip_ros'
    monkeypatch.delenv('XDG_RUNTIME_DIR')
    assert default_run_dir().name.startswith('softgrip_ros-')


def test_a_second_rig_cannot_take_a_run_directory_in_use(tmp_path):
    from softgrip_ros.model.rig import load_rig
    from softgrip_ros.sim.fake_rig import FakeRig

    rig = load_rig(Path(__file__).resolve().parents[2] / 'config/rig.yaml')
    first = FakeRig(rig, run_dir=tmp_path)
    try:
        with pytest.raises(ConfigError, match='in use by another fake rig'):
            FakeRig(rig, run_dir=tmp_path)
        assert (tmp_path / 'imu').is_symlink()
    finally:
        first.close()
    FakeRig(rig, run_dir=tmp_path).close()  # free again once the first has gone


def test_unplugging_leaves_a_link_that_is_no_longer_ours(tmp_path):
    a = PtyPort(tmp_path, 'ttyX')
    b = PtyPort(tmp_path, 'ttyX')  # the same path handed to another port
    a.unplug()
    assert b.path.is_symlink()
    b.close()
    assert not b.path.exists()


def test_a_slow_host_never_sees_a_frame_cut_in_half(tmp_path):
    from softgrip_ros.devices import protocol

    port = PtyPort(tmp_path, 'ttySLOW')
    host = SerialPort(str(port.path), 460800, timeout=0.05)
    try:
        frame = protocol.encode(protocol.ImuRaw((1, 2, 3), 4, (5, 6, 7)), 0, 0)
        sent = 0
        for seq in range(3000):  # far more than the pty holds while nobody reads
            sent += port.write(protocol.encode(protocol.ImuRaw((1, 2, 3), 4, (5, 6, 7)),
                                               seq, 0))
        parser = protocol.BinaryParser()
        frames = []
        for _ in range(500):
            port.write(b'')  # lets queued bytes go as the host drains the pty
            data = host.read(4096)
            if not data and not port._pending:
                break
            frames += parser.feed(data)
        assert frames and parser.stats.bad_crc == 0 and parser.stats.bad_length == 0
        assert sent == len(frames) * len(frame)
        assert parser.stats.sequence_gaps <= 1  # whole bursts dropped at most, never halves
    finally:
        host.close()
        port.close()
