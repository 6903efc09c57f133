"""The package's Fast DDS participant profile: when a process takes it, and what it says."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

from afsmc_common import discovery

NAMESPACE = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"


def _discovery_config(path: Path) -> ElementTree.Element:
    root = ElementTree.parse(path).getroot()
    participant = root.find(f"{NAMESPACE}participant")
    assert participant is not None and participant.get("is_default_profile") == "true"
    config = participant.find(f"{NAMESPACE}rtps/{NAMESPACE}builtin/{NAMESPACE}discovery_config")
    assert config is not None
    return config


def test_a_process_takes_the_profile_and_its_children_keep_it():
    environ: dict[str, str] = {}
    path = discovery.use_participant_profile(environ)
    assert path is not None and environ[discovery.PROFILES_VARIABLE] == str(path)
    config = _discovery_config(path)
    lease = config.find(f"{NAMESPACE}leaseAnnouncement")
    seconds = int(lease.findtext(f"{NAMESPACE}sec")) + int(lease.findtext(f"{NAMESPACE}nanosec")) * 1e-9
    assert seconds == discovery.ANNOUNCEMENT_PERIOD < 3.0  # Fast DDS's own period is 3 s
    # a child inherits the variable: it takes the same profile again, not "the user's"
    child = dict(environ)
    assert discovery.use_participant_profile(child) == path and child == environ


def test_bringups_profile_announces_often_at_first_and_is_dropped_outside(monkeypatch):
    monkeypatch.delenv(discovery.PROFILES_VARIABLE, raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    import os

    with discovery.bringup_participant_profile() as path:
        assert os.environ[discovery.PROFILES_VARIABLE] == str(path)
        count = _discovery_config(path).findtext(f"{NAMESPACE}initialAnnouncements/{NAMESPACE}count")
        assert int(count) == discovery.BRINGUP_ANNOUNCEMENTS
    assert discovery.PROFILES_VARIABLE not in os.environ
    nodes = discovery.use_participant_profile({})
    assert nodes != path and discovery.is_own_profile(str(nodes)) and discovery.is_own_profile(str(path))


def test_a_users_profile_or_another_rmw_is_left_alone(tmp_path):
    mine = tmp_path / "my_profiles.xml"
    mine.write_text("<profiles/>")
    environ = {discovery.PROFILES_VARIABLE: str(mine)}
    assert discovery.use_participant_profile(environ) is None
    assert environ == {discovery.PROFILES_VARIABLE: str(mine)}
    environ = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert discovery.use_participant_profile(environ) is None
    assert discovery.PROFILES_VARIABLE not in environ
    assert discovery.use_participant_profile({"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}) is not None


def test_the_file_is_replaced_whole_when_it_is_not_the_profile(tmp_path, monkeypatch):
    monkeypatch.setattr(discovery.tempfile, "tempdir", str(tmp_path))
    text = discovery.participant_profile()
    path = discovery.profile_path(text)
    assert path.parent.parent == tmp_path
    assert discovery.use_participant_profile({}) == path
    assert path.parent.stat().st_mode & 0o777 == 0o700
    path.write_text("<profiles")  # cut short (a writer killed halfway, by an older version)
    assert discovery.use_participant_profile({}) == path
    assert path.read_text() == text
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temporary file left


def test_a_directory_others_may_write_is_not_trusted(tmp_path, monkeypatch):
    monkeypatch.setattr(discovery.tempfile, "tempdir", str(tmp_path))
    directory = discovery.profile_directory()
    directory.mkdir(mode=0o777)
    directory.chmod(0o777)  # as another user's, or a careless one, would leave it
    environ: dict[str, str] = {}
    assert discovery.use_participant_profile(environ) is None and environ == {}
    directory.rmdir()
    directory.symlink_to(tmp_path)  # a link in its place
    assert discovery.use_participant_profile(environ) is None and environ == {}


def test_an_unwritable_temporary_directory_leaves_fast_dds_defaults(tmp_path, monkeypatch):
    missing = tmp_path / "gone"
    monkeypatch.setattr(discovery.tempfile, "tempdir", str(missing))
    environ: dict[str, str] = {}
    assert discovery.use_participant_profile(environ) is None and environ == {}


def test_reliable_writers_send_a_heartbeat_every_heartbeat_period():
    """The default data_writer profile sets the heartbeat period (Fast DDS's own is 3 s)."""
    root = ElementTree.parse(discovery.use_participant_profile({})).getroot()
    writer = root.find(f"{NAMESPACE}data_writer")
    assert writer is not None and writer.get("is_default_profile") == "true"
    period = writer.find(f"{NAMESPACE}times/{NAMESPACE}heartbeatPeriod")
    seconds = int(period.findtext(f"{NAMESPACE}sec")) + int(period.findtext(f"{NAMESPACE}nanosec")) * 1e-9
    assert seconds == discovery.HEARTBEAT_PERIOD < 3.0


@pytest.mark.ros
def test_fast_dds_takes_the_profile_without_a_complaint(ros_env):
    """A process with the profile creates a participant and a reliable publisher, and Fast DDS's
    XML parser says nothing on stderr (it logs a profile it cannot read and goes on with its
    defaults)."""
    script = (
        "import rclpy\n"
        "from sensor_msgs.msg import JointState\n"
        "from afsmc_common import discovery\n"
        "from afsmc_common.runtime import STREAM_QOS\n"
        "assert discovery.use_participant_profile() is not None\n"
        "rclpy.init()\n"
        "node = rclpy.create_node('profile_probe')\n"
        "node.create_publisher(JointState, 'profile_probe', STREAM_QOS).publish(JointState())\n"
        "node.destroy_node()\n"
        "rclpy.shutdown()\n")
    env = {**ros_env, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                     ros_env.get("PYTHONPATH", "")])}
    env.pop(discovery.PROFILES_VARIABLE, None)
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert "XML" not in done.stderr and "Error" not in done.stderr, done.stderr
