"""A limit on how long an idle CPU takes to wake, held while a process runs (Linux's CPU
latency QoS, the file /dev/cpu_dma_latency).

A CPU with nothing to run idles until a timer or an interrupt wakes it. On a virtual machine
that means halting the virtual CPU: the host then has to run it again before the timer's
thread can, which takes it tens to hundreds of microseconds, now and then most of a 1 ms
period. A 1 kHz loop whose CPU idles between its periods pays that wake-up every period.

A process asks for a limit by writing it (microseconds, a 32-bit integer) to
/dev/cpu_dma_latency and keeping the file open: cpuidle then only takes idle states that wake
within it, and 0 makes an idle CPU poll instead of halting. This is what rt-tests' cyclictest
does while it measures. The kernel keeps the lowest of all open requests, for every CPU of the
machine, and drops a request when its file is closed, at the latest when the process ends.
Polling keeps the CPUs busy (no power saving, on a virtual machine no host time given back)
for as long as the request is held.

No ROS here: the nodes hold their limit through afsmc_common.runtime.hold_cpu_latency_limit,
which logs it and reports it in the `scheduling` status event; the benchmarks hold the same
limit around their bare references.
"""

from __future__ import annotations

import os
import struct

#: the character device of the CPU latency QoS
DEVICE = "/dev/cpu_dma_latency"
#: the largest limit a parameter may ask for [us] (the kernel's own default is 2000 s: none)
MAXIMUM = 1_000_000
#: a limit of -1: no request (the machine's power management as it is)
NONE = -1


class CpuLatencyLimit:
    """One request for a CPU wake-up latency limit, held while the object holds the file.

    hold(us) opens the device (once) and writes the limit; a later hold(us) changes it;
    release() closes the file, which ends the request. `limit` is the limit held [us], NONE
    when none is. Also a context manager that releases on exit."""

    def __init__(self, device: str = DEVICE) -> None:
        self.device = device
        self.limit = NONE
        self._fd: int | None = None

    def hold(self, microseconds: int) -> None:
        """Ask for a wake-up latency of at most `microseconds` (0..MAXIMUM). ValueError for a
        limit out of range; OSError when the device cannot be opened or written (it needs write
        access: root, or a rule that grants it), with no request left behind."""
        if isinstance(microseconds, bool) or not isinstance(microseconds, int):
            raise ValueError(f"a CPU latency limit is a whole number of microseconds, got {microseconds!r}")
        if not 0 <= microseconds <= MAXIMUM:
            raise ValueError(f"a CPU latency limit must be in 0..{MAXIMUM} us, got {microseconds}")
        opened = self._fd is None
        fd = os.open(self.device, os.O_WRONLY | os.O_CLOEXEC) if opened else self._fd
        try:
            written = os.write(fd, struct.pack("=i", microseconds))
            if written != 4:
                raise OSError(f"{self.device} took {written} of the limit's 4 bytes")
        except OSError:
            if opened:
                os.close(fd)
            raise
        self._fd, self.limit = fd, microseconds

    def release(self) -> None:
        """End the request (nothing when none is held)."""
        if self._fd is not None:
            os.close(self._fd)
        self._fd, self.limit = None, NONE

    def __enter__(self) -> CpuLatencyLimit:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def limit_in_force(device: str = DEVICE) -> int | None:
    """The machine's limit in force [us]: the lowest of all requests held (the kernel's default,
    2000000000, when none is); None when the device cannot be read."""
    try:
        fd = os.open(device, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        data = os.read(fd, 4)
    except OSError:
        return None
    finally:
        os.close(fd)
    return struct.unpack("=i", data)[0] if len(data) == 4 else None
