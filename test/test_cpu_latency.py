"""The CPU wake-up latency limit a realtime process holds (afsmc_common.cpu_latency): what it
writes, that it holds one request and lets it go, and what it refuses. ROS-free; the nodes'
side (the parameter, the `scheduling` event) is in test_graph."""

from __future__ import annotations

import os
import struct

import pytest

from afsmc_common.cpu_latency import DEVICE, MAXIMUM, NONE, CpuLatencyLimit, limit_in_force

#: the kernel's default limit, in force while no process holds one (2000 s: none)
KERNEL_DEFAULT = 2_000_000_000


def _open_files() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_a_limit_is_written_as_one_int32_held_on_one_file_and_released(tmp_path):
    device = tmp_path / "cpu_dma_latency"  # a plain file records what the device is sent
    device.write_bytes(b"")
    files = _open_files()
    limit = CpuLatencyLimit(str(device))
    assert limit.limit == NONE
    limit.hold(0)
    assert limit.limit == 0 and _open_files() == files + 1
    limit.hold(25)  # a new limit is written to the same request, not to a second one
    assert limit.limit == 25 and _open_files() == files + 1
    limit.release()
    assert limit.limit == NONE and _open_files() == files
    assert device.read_bytes() == struct.pack("=i", 0) + struct.pack("=i", 25)
    limit.release()  # nothing held: nothing to do
    with CpuLatencyLimit(str(device)) as held:
        held.hold(MAXIMUM)
    assert held.limit == NONE and _open_files() == files, "the context ends the request"


@pytest.mark.parametrize("value", [-1, MAXIMUM + 1, 1.5, True, "0"])
def test_a_limit_out_of_range_or_not_a_whole_number_is_refused_and_nothing_held(tmp_path, value):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    files = _open_files()
    limit = CpuLatencyLimit(str(device))
    with pytest.raises(ValueError, match="CPU latency limit"):
        limit.hold(value)
    assert limit.limit == NONE and _open_files() == files and device.read_bytes() == b""


def test_a_device_that_cannot_be_opened_leaves_no_request_and_no_open_file(tmp_path):
    files = _open_files()
    limit = CpuLatencyLimit(str(tmp_path / "missing"))
    with pytest.raises(OSError):
        limit.hold(0)
    assert limit.limit == NONE and _open_files() == files
    assert limit_in_force(str(tmp_path / "missing")) is None


def test_a_device_that_refuses_the_write_leaves_no_open_file(tmp_path):
    files = _open_files()
    limit = CpuLatencyLimit("/dev/full")  # opens for writing, every write fails (ENOSPC)
    if not os.access("/dev/full", os.W_OK):
        pytest.skip("no writable /dev/full here")
    with pytest.raises(OSError):
        limit.hold(0)
    assert limit.limit == NONE and _open_files() == files


@pytest.mark.skipif(not os.access(DEVICE, os.W_OK), reason=f"{DEVICE} is not writable here")
def test_the_kernel_keeps_the_limit_while_the_file_is_held_and_drops_it_after():
    before = limit_in_force()
    assert before is not None
    with CpuLatencyLimit() as limit:
        limit.hold(0)
        assert limit_in_force() == 0, "the lowest request is in force"
    if before == KERNEL_DEFAULT:  # nobody else held one: the machine is back to no limit
        assert limit_in_force() == KERNEL_DEFAULT
