"""How this package's DDS participants announce themselves on the domain (Fast DDS profile).

Fast DDS (the default rmw) makes a participant known by announcements: a few at its start, then
one every 3 s. A participant created next to others that were there first hears of them at
their next periodic announcement when it missed their answer to its own start, which on these
machines it did in about a third of the tries: 1 to 2.9 s after its start (a bare rclpy node
watching for two nodes started 2.5 s before it). bringup's census (pendulum_experiment.bringup)
has to see every node of the run's names that was on the domain before the run, and it waits
for the slowest of those announcements; so every participant of this package announces itself
every ANNOUNCEMENT_PERIOD s instead, and the census lasts a few of those periods.

`use_participant_profile` points Fast DDS at such a profile (the environment variable
FASTRTPS_DEFAULT_PROFILES_FILE) before rclpy.init, unless the user chose a profiles file of their
own or another rmw: then their discovery settings hold, and a stray node of theirs may be seen
only once the run runs (bringup then marks the run corrupted instead of refusing it). Processes
started from one that took the profile inherit the variable and the profile. bringup's own
participant, created before every process of its run, also announces itself every 0.1 s for its
first BRINGUP_ANNOUNCEMENTS periods (Fast DDS: 5), so that the run's nodes hear of it at once.

The profile also makes every reliable writer send its heartbeat every HEARTBEAT_PERIOD s
(Fast DDS: 3 s). A reader acknowledges what it got when a heartbeat asks it to, and the writer
then drops the acknowledged samples from its history: with the streams' keep_last 5000 and a
heartbeat every 3 s, each acknowledgement released some 3000 samples at once, 1 to 2 ms of Fast
DDS's receive thread in the plant and the controller, several times every 3 s, which made the
1 kHz loop miss periods. Every 0.1 s, each releases about 100.
"""

from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from pathlib import Path

#: the environment variable Fast DDS reads its default profiles file from
PROFILES_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: period [s] of a participant's announcements after its first ones (Fast DDS's default: 3 s)
ANNOUNCEMENT_PERIOD = 0.25
#: period [s] of a reliable writer's heartbeats (Fast DDS's default: 3 s), see participant_profile
HEARTBEAT_PERIOD = 0.1
#: the rmw this profile is for (RMW_IMPLEMENTATION unset means it too)
FAST_DDS = "rmw_fastrtps_cpp"

#: bringup's first announcements, 0.1 s apart (Fast DDS's default: 5)
BRINGUP_ANNOUNCEMENTS = 40
#: the start of the name of the profile files' directory (in the temporary directory)
PROFILE_PREFIX = "afsmc_pendulum_participant_"


def participant_profile(initial_announcements: int = 5) -> str:
    """The Fast DDS profile of this package's participants: `initial_announcements` 0.1 s apart,
    then one every ANNOUNCEMENT_PERIOD s."""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="afsmc_pendulum" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <initialAnnouncements><count>{initial_announcements}</count><period><nanosec>100000000</nanosec></period></initialAnnouncements>
      <leaseAnnouncement><sec>0</sec><nanosec>{round(ANNOUNCEMENT_PERIOD * 1e9)}</nanosec></leaseAnnouncement>
    </discovery_config></builtin></rtps>
  </participant>
  <data_writer profile_name="afsmc_pendulum_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>{round(HEARTBEAT_PERIOD * 1e9)}</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def profile_directory() -> Path:
    """This user's directory of profile files: `afsmc_pendulum_<uid>` in the temporary
    directory, private to the user (mode 0700)."""
    return Path(tempfile.gettempdir()) / f"{PROFILE_PREFIX}{os.getuid()}"


def profile_path(text: str) -> Path:
    """Where profile `text` is kept: one file per text in `profile_directory()` (written once,
    never changed: its name holds the text's digest)."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    return profile_directory() / f"{digest}.xml"


def _private_directory(path: Path) -> None:
    """Make `path` (mode 0700) unless it is there; raise OSError unless it is then a directory
    of this user's that no one else may write (not a link another user left in /tmp)."""
    try:
        path.mkdir(mode=0o700)
    except FileExistsError:
        pass
    info = os.lstat(path)
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o022:
        raise PermissionError(f"{path} is not a private directory of this user")


def _write_profile(path: Path, text: str) -> None:
    """Write `text` to `path` whole (a temporary file renamed over it), unless it is there."""
    _private_directory(path.parent)
    try:
        if path.read_text() == text:
            return
    except OSError:
        pass
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.stem + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as file:
            file.write(text)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def is_own_profile(path: str) -> bool:
    """True if `path` names a profile file of this package (not one the user chose)."""
    return Path(path).parent == profile_directory()


def use_participant_profile(environ: MutableMapping[str, str] | None = None,
                            initial_announcements: int = 5) -> Path | None:
    """Set FASTRTPS_DEFAULT_PROFILES_FILE in `environ` (os.environ by default) to the file of
    `participant_profile(initial_announcements)`, which this writes if needed; return its path.
    Leave `environ` as it is, and return None, when it names another rmw or a profiles file the
    user chose, or when the file cannot be written (a read-only temporary directory): Fast DDS's
    defaults then hold."""
    environ = os.environ if environ is None else environ
    if environ.get("RMW_IMPLEMENTATION", FAST_DDS) != FAST_DDS:
        return None
    chosen = environ.get(PROFILES_VARIABLE)
    if chosen and not is_own_profile(chosen):
        return None
    text = participant_profile(initial_announcements)
    path = profile_path(text)
    try:
        _write_profile(path, text)
    except OSError:
        return None
    environ[PROFILES_VARIABLE] = str(path)
    return path


@contextmanager
def bringup_participant_profile() -> Iterator[Path | None]:
    """While inside, os.environ names bringup's profile (BRINGUP_ANNOUNCEMENTS first
    announcements), unless the user chose a profiles file or another rmw: the participant of a
    node created inside takes it. The variable is as it was before once outside."""
    before = os.environ.get(PROFILES_VARIABLE)
    try:
        yield use_participant_profile(os.environ, initial_announcements=BRINGUP_ANNOUNCEMENTS)
    finally:
        if before is None:
            os.environ.pop(PROFILES_VARIABLE, None)
        else:
            os.environ[PROFILES_VARIABLE] = before
