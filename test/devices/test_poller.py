"""The I2C polling reader, without ROS: bounded retries, re-initialisation, realignment."""

from __future__ import annotations

import threading
import time

from softgrip_ros.devices.link import DeviceLink
from softgrip_ros.devices.poller import PollingReader
from softgrip_ros.errors import DeviceError


class Chip:
    """A device whose reads fail on demand; counts opens and FIFO resets."""

    def __init__(self) -> None:
        self.failing = 0          # reads left to fail
        self.reads = 0
        self.realigned = 0
        self.opens = 0

    def open(self) -> Chip:
        self.opens += 1
        return self

    def close(self) -> None:
        pass

    def read(self) -> list[int]:
        self.reads += 1
        if self.failing:
            self.failing -= 1
            raise DeviceError('remote I/O error')
        return [self.reads]


def wait_for(condition, timeout=5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def run(chip: Chip, samples: int, retries: int = 3):
    """Poll ``chip`` until ``samples`` reads came through; return the reader and what it gave."""
    got, gaps, warnings = [], [], []
    link = DeviceLink(chip.open)
    reader = PollingReader(link, chip.read, got.append, poll_s=0.002, retries=lambda: retries,
                           realign=lambda: setattr(chip, 'realigned', chip.realigned + 1),
                           on_gap=lambda: gaps.append(1), on_warning=warnings.append)
    reader.start()
    try:
        assert wait_for(lambda: len(got) >= samples)
    finally:
        reader.stop()
        link.close()
    return reader, got, gaps, warnings


def test_samples_are_handed_on_as_read():
    reader, _, gaps, _ = run(Chip(), 20)
    assert reader.running is False and reader.error is None and gaps == []


def test_a_burst_of_failures_is_retried_and_realigned_without_reinitialising():
    chip = Chip()
    chip.failing = 2
    reader, _, gaps, warnings = run(chip, 5, retries=3)
    assert reader.read_errors == 2 and reader.reinitialisations == 0
    assert len(warnings) == 2 and len(gaps) == 2
    assert chip.realigned == 2 and chip.opens == 1   # realigned before the read after each


def test_failures_past_the_retries_fail_the_link_and_it_reopens():
    chip = Chip()
    chip.failing = 5
    reader, _, _, _ = run(chip, 3, retries=1)
    assert reader.reinitialisations >= 1 and chip.opens >= 2


def test_a_handler_that_raises_ends_the_thread_with_its_error_kept():
    chip = Chip()
    link = DeviceLink(chip.open)
    boom = threading.Event()

    def handler(samples):
        boom.set()
        raise RuntimeError('a bug')
    reader = PollingReader(link, chip.read, handler, poll_s=0.002, retries=lambda: 3)
    reader.start()
    assert boom.wait(5.0) and wait_for(lambda: not reader.running)
    assert isinstance(reader.error, RuntimeError)
    link.close()
