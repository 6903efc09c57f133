"""The loop across two hosts (scripts/two_hosts.py), the hosts being two network namespaces the
test makes itself, joined by a veth pair (10.231.0.1/24 - 10.231.0.2/24), loopback up in each,
each side with a /dev/shm and a host name of its own (test/netns.py), as two machines have.

- the plant side (plant + bag) in one namespace, the controller side (controller + reference) in
  the other, discovery limited to the link (LOCALHOST + ROS_STATIC_PEERS = the other's address):
  in lockstep the trajectory equals `simulate` bit for bit, and the metrics too;
- the loop did cross the link (each veth end sent at least 50 bytes per sample), every node ran
  in its side's namespace and none in the root namespace, and nothing is left running;
- a side whose peer never comes says so in one line, within its graph timeout.

Skipped when not root or without iproute2's `ip`; the namespaces are removed (what still runs in
them killed) even when a test fails.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from netns import VethLink, netns_available  # noqa: E402

from pendulum_experiment.closed_loop import COLUMNS, read_trajectory, run_metrics, simulate  # noqa: E402
from pendulum_experiment.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "two_hosts.py"
RUN_TIMEOUT = 300.0


@pytest.fixture
def link(request):
    """Two namespaces and the veth pair between them, removed at the end whatever happens."""
    why = netns_available()
    if why is not None:
        pytest.skip(why)
    try:
        made = VethLink.create()
    except RuntimeError as error:  # e.g. a container without CAP_SYS_ADMIN
        pytest.skip(str(error))
    request.addfinalizer(made.remove)
    return made


def side_environment(ros_env: dict[str, str]) -> dict[str, str]:
    env = dict(ros_env)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def start_side(link: VethLink, host: int, side: str, out: Path, env: dict[str, str], *args: str):
    peer = link.addresses[1 - host]
    return subprocess.Popen([*link.exec_prefix(host), sys.executable, str(SCRIPT), side, "--peer", peer,
                             "--out", str(out), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def finish(process: subprocess.Popen, timeout: float = RUN_TIMEOUT) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        return -9, out, err
    return process.returncode, out, err


def test_the_loop_across_two_namespaces_equals_simulate(ros_env, link, tmp_path):
    duration = 3.0
    env = side_environment(ros_env)
    args = ("--duration", str(duration), "--mode", "lockstep")
    sent_before = (link.bytes_sent(0), link.bytes_sent(1))
    plant = start_side(link, 0, "plant", tmp_path / "plant", env, *args)
    controller = start_side(link, 1, "controller", tmp_path / "controller", env, *args)
    plant_code, plant_out, plant_err = finish(plant)
    controller_code, _, controller_err = finish(controller, timeout=60.0)
    assert plant_code == 0, f"plant side failed ({plant_code}): {plant_err[-3000:]}"
    assert controller_code == 0, f"controller side failed ({controller_code}): {controller_err[-3000:]}"
    deadline = time.monotonic() + 10.0
    while (link.pids(0) or link.pids(1)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not link.pids(0) and not link.pids(1), "processes left in the namespaces"

    scenario = load_scenario("generic_orbit")
    offline = simulate(scenario, duration)
    rows = read_trajectory(tmp_path / "plant" / "trajectory.csv")
    assert list(rows) == list(COLUMNS)
    assert len(rows["t"]) == offline.data.shape[0] == round(duration / 1e-3) + 1
    for i, name in enumerate(COLUMNS):  # bit for bit, across the link
        np.testing.assert_array_equal(rows[name], offline.data[:, i], err_msg=name)
    metrics = json.loads((tmp_path / "plant" / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(run_metrics(offline)))
    graph = json.loads((tmp_path / "plant" / "graph.json").read_text())
    assert graph["plant"]["lockstep_timeouts"] == 0
    assert "rms tracking error" in plant_out

    # the samples went one way over the veth pair and the commands the other
    samples = len(rows["t"])
    sent = (link.bytes_sent(0) - sent_before[0], link.bytes_sent(1) - sent_before[1])
    print(f"{samples} samples; bytes over the link: plant -> controller {sent[0]}, "
          f"controller -> plant {sent[1]}")
    assert sent[0] >= 50 * samples and sent[1] >= 50 * samples, sent
    # every node in its side's namespace, none in the root namespace (the test's)
    root = os.readlink("/proc/self/ns/net")
    for side, host, names in (("plant", 0, {"pendulum_sim", "recorder"}),
                              ("controller", 1, {"afsmc_controller", "orbit_reference"})):
        manifest = json.loads((tmp_path / side / "nodes.json").read_text())
        assert names <= set(manifest), (side, manifest)
        assert manifest["environment"]["ROS_STATIC_PEERS"] == link.addresses[1 - host]
        assert manifest["environment"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        for name in names:
            assert manifest[name]["network_namespace"] == link.inode(host) != root, (side, name)


def test_a_side_whose_peer_never_comes_says_so(ros_env, link, tmp_path):
    env = side_environment(ros_env)
    started = time.monotonic()
    plant = start_side(link, 0, "plant", tmp_path / "plant", env, "--duration", "1",
                       "--graph-timeout", "8", "--run-timeout", "1")
    code, _, err = finish(plant, timeout=120.0)
    assert code == 1, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("two_hosts plant: no answer from the controller's host within 8 s"), last
    assert time.monotonic() - started < 90.0
    assert not link.pids(0)
    assert (tmp_path / "plant" / "run.mcap").is_file()  # the recorder finished its (empty) bag
