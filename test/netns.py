"""Two network namespaces joined by a veth pair: two "hosts" on one machine, for tests and benches.

    link = VethLink.create()          # needs root and iproute2's `ip`
    try:
        subprocess.run(link.exec_prefix(0) + ["python", ...])   # runs on host 0 (10.231.0.1)
    finally:
        link.remove()                  # kills what still runs inside, deletes both namespaces

Each namespace has its loopback up and one end of the pair with a static address
(10.231.0.1/24 and 10.231.0.2/24 by default); the pair is made inside the namespaces (nothing of
it is ever in the root namespace) and goes with them. Names carry the pid, so that two test
runs on one machine never meet.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass


def netns_available() -> str | None:
    """None if network namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "not root (ip netns needs CAP_SYS_ADMIN)"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


@dataclass
class VethLink:
    namespaces: tuple[str, str]
    devices: tuple[str, str]
    addresses: tuple[str, str]
    prefix_length: int = 24

    @classmethod
    def create(cls, addresses: tuple[str, str] = ("10.231.0.1", "10.231.0.2"), tag: str = "") -> VethLink:
        """Make both namespaces, the pair between them and their addresses; on any failure,
        remove what was made and raise."""
        name = f"afsmc{tag}{os.getpid()}"
        device = f"af{tag}{os.getpid()}"[-14:]  # a device name has at most 15 characters
        link = cls((f"{name}_a", f"{name}_b"), (f"{device}a", f"{device}b"), addresses)
        try:
            for namespace in link.namespaces:
                _ip("netns", "add", namespace)
                _ip("-n", namespace, "link", "set", "lo", "up")
            _ip("link", "add", link.devices[0], "netns", link.namespaces[0], "type", "veth",
                "peer", "name", link.devices[1], "netns", link.namespaces[1])
            for namespace, device, address in zip(link.namespaces, link.devices, link.addresses):
                _ip("-n", namespace, "addr", "add", f"{address}/{link.prefix_length}", "dev", device)
                _ip("-n", namespace, "link", "set", device, "up")
            link.wait_until_up()
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired, TimeoutError) as error:
            link.remove()
            detail = getattr(error, "stderr", "") or ""
            raise RuntimeError(f"cannot make the namespaces: {error} {detail.strip()}") from None
        return link

    def wait_until_up(self, timeout: float = 10.0) -> None:
        """Wait until both ends are operationally up (carrier: the kernel reports it up to a
        second after `link set up`): DDS lists the interfaces it announces when a participant
        starts, and one that is not running yet would be left out of its locators."""
        deadline = time.monotonic() + timeout
        while True:
            states = []
            for namespace, device in zip(self.namespaces, self.devices):
                out = _ip("-n", namespace, "-j", "link", "show", "dev", device)
                states.append(json.loads(out.stdout)[0].get("operstate"))
            if all(state == "UP" for state in states):
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"the veth pair is not up after {timeout} s: {states}")
            time.sleep(0.05)

    def exec_prefix(self, host: int) -> list[str]:
        """The command prefix that runs a command on host 0 or 1: inside its network namespace,
        with a /dev/shm of its own (a tmpfs mounted in the mount namespace that `ip netns exec`
        makes for the command), as two machines have: DDS's shared-memory transport then cannot
        reach the other "host" (nor meet its segments) and the samples cross the veth pair."""
        return ["ip", "netns", "exec", self.namespaces[host], "unshare", "--uts", "sh", "-c",
                f'hostname {self.namespaces[host].replace("_", "-")} && '
                'mount -t tmpfs -o mode=1777,size=1g afsmc_shm /dev/shm && exec "$@"', "sh"]

    def pids(self, host: int) -> list[int]:
        out = _ip("netns", "pids", self.namespaces[host], check=False)
        return [int(pid) for pid in out.stdout.split()] if out.returncode == 0 else []

    def bytes_sent(self, host: int) -> int:
        """Bytes host 0 or 1 has sent over the link (its veth's tx counter)."""
        out = _ip("-n", self.namespaces[host], "-s", "-j", "link", "show", "dev", self.devices[host])
        return int(json.loads(out.stdout)[0]["stats64"]["tx"]["bytes"])

    def inode(self, host: int) -> str | None:
        """The namespace's identity as /proc/PID/ns/net names it (net:[inode])."""
        try:
            return f"net:[{os.stat(f'/run/netns/{self.namespaces[host]}').st_ino}]"
        except OSError:
            return None

    def remove(self) -> None:
        """Kill every process still inside either namespace, then delete both (the pair goes with
        them). Safe to call twice, and on a half-made link."""
        for host in (0, 1):
            for pid in self.pids(host):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 10.0
        while any(self.pids(host) for host in (0, 1)) and time.monotonic() < deadline:
            time.sleep(0.1)
        for namespace in self.namespaces:
            _ip("netns", "del", namespace, check=False)
