"""Graph identity: is the graph on this ROS domain the one that bringup started? (no ROS import)

Two graphs on one ROS domain (a user who forgot ROS_DOMAIN_ID, or a plant started by hand next
to a running bringup) share every topic: each controller answers both plants, each recorder
records both, and nothing in the data says so. bringup therefore checks, with three plain
pieces that its node feeds with what the ROS graph shows:

* `lock_domain` / `claim_free_domain`: one bringup per ROS domain on this machine. The lock is
  an exclusive `flock` on <tmp>/afsmc_pendulum_bringup/domain-<id>.lock, held for the whole
  run and dropped by the kernel when the process ends however it ends, so a second bringup on
  the same domain is refused at once, before it starts anything (DDS discovery of an existing
  graph takes up to one announcement period, 3 s with Fast DDS's defaults, so the lock is what
  makes the refusal immediate). `claim_free_domain` takes the first domain of a list whose
  lock is free (`bringup --domain-id auto`).
* `GraphCensus`: from snapshots of the graph (fully qualified node names, and the publishers
  of the loop's topics with their endpoint GIDs) it tells what is not of the run. A node with
  the name of one of the run's nodes that the run did not start, a second publisher of one of
  them, or a foreign publisher of the plant's `command` (which nothing stands between and the
  plant) are *intruders*: the run can no longer be told apart from another graph. Before the
  loop runs, any other node in the run's namespace is one too (bringup refuses); afterwards
  such a node without a publisher on the loop's topics is only a *visitor*. Foreign publishers
  on the other loop topics (joint_states, reference, /clock, ...), e.g. from a node in another
  namespace, are reported, not fatal: the controller rejects what it must not take, and the
  run's rows hold only the run's own samples (`SampleStream`).
* `run_enclave`: the run's own enclave. bringup starts every process of a run (and its own
  node) with `--ros-args --enclave /afsmc_pendulum/run_<token>`, a token of that run alone. With
  ROS security off (bringup never turns it on) an enclave grants nothing: it is only a name that
  each participant carries in its discovery data, and a node in an enclave talks to every other
  node as before (the recorder, the bag player, a `ros2 run` or `ros2 topic echo` of a user).
  The graph lists each node with its enclave, so a node of one of the run's names in another
  enclave (a plant started by hand has "/") is not the run's, even when it is seen only after
  the run started its own node of that name, or in its place while the run's is not listed yet.
* `SampleStream`: which messages of a topic are the one publisher's stream. The plant (and the
  controller answering it) publishes exactly one sample per sample time t_k = t0 + k T, in
  order, and re-sends only identical bytes. While the topic has no other publisher every
  sample time is taken as it comes (a reader that fell behind may have lost some); while it has
  one, only the next sample time of the stream is taken, so that a foreign message (ahead,
  behind, off the grid, or a copy of a sample time already held with other values) never takes
  the place of the run's own. Only a foreign message that arrives with exactly the next sample
  time, before the run's own, cannot be told apart: the stream then holds two different
  messages for one sample time and says so (`ambiguous`).

Per-message publisher GIDs would attribute each message directly, but rclpy (Jazzy) gives no
publisher GID in a subscription's MessageInfo (only timestamps and sequence numbers), and its
EventsExecutor gives no MessageInfo at all; endpoint GIDs come from the graph
(`get_publishers_info_by_topic`).
"""

from __future__ import annotations

import fcntl
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

#: where bringup's per-domain locks live
LOCK_DIR = Path(tempfile.gettempdir()) / "afsmc_pendulum_bringup"
#: the enclaves bringup's runs start their processes in (`run_enclave`); never a security
#: enclave: ROS security stays off, the enclave only names the run on the graph
ENCLAVE_ROOT = "/afsmc_pendulum"
#: ROS domain ids a Fast DDS participant can use on Linux (its port arithmetic ends at 232)
DOMAIN_IDS = range(0, 233)
#: what `bringup --domain-id auto` picks from: the ids left to people (1..100); 0 is the
#: default every unconfigured ROS process shares
AUTO_DOMAIN_IDS = range(1, 101)


class DomainBusy(RuntimeError):
    """Another bringup holds the ROS domain (or every candidate domain); the message says who."""


@dataclass
class DomainLock:
    """An exclusive lock on one ROS domain for this machine's bringups, held until `release`."""

    domain_id: int
    path: Path
    handle: IO[str] | None = field(default=None, repr=False)

    def release(self) -> None:
        if self.handle is not None:
            self.handle.close()  # closing the file drops the flock
            self.handle = None


def lock_domain(domain_id: int, owner: str, lock_dir: Path = LOCK_DIR) -> DomainLock:
    """Take the lock of `domain_id`, writing `owner` (who holds it, in words) into the lock file.

    Raises DomainBusy naming the holder when another process holds it.
    """
    lock_dir.mkdir(parents=True, exist_ok=True)
    path = lock_dir / f"domain-{domain_id}.lock"
    try:
        handle = open(path, "a+")
    except OSError as error:
        raise DomainBusy(f"cannot open the domain lock {path}: {error.strerror}") from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        holder = handle.read().strip() or "another bringup"
        handle.close()
        raise DomainBusy(holder) from None
    handle.seek(0)
    handle.truncate()
    handle.write(owner + "\n")
    handle.flush()
    return DomainLock(domain_id, path, handle)


def claim_free_domain(candidates: Iterable[int], owner: str, lock_dir: Path = LOCK_DIR,
                      start: int = 0) -> DomainLock:
    """Lock the first of `candidates` (tried from index `start` on, wrapping) that no other
    bringup holds; raise DomainBusy when every one is held."""
    ids = list(candidates)
    if not ids:
        raise DomainBusy("no candidate domain")
    for offset in range(len(ids)):
        try:
            return lock_domain(ids[(start + offset) % len(ids)], owner, lock_dir)
        except DomainBusy:
            continue
    raise DomainBusy(f"every ROS domain in {ids[0]}..{ids[-1]} is held by another bringup")


def parse_domain_id(text: str) -> int:
    """Return the ROS domain id written in `text` (ROS_DOMAIN_ID or --domain-id); ValueError
    with the reason if it is none."""
    try:
        value = int(text.strip())
    except ValueError:
        raise ValueError(f"a ROS domain id is an integer in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}, "
                         f"got {text!r}") from None
    if value not in DOMAIN_IDS:
        raise ValueError(f"a ROS domain id is in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}, got {value}")
    return value


def run_enclave(token: str) -> str:
    """Return the enclave of one run, ENCLAVE_ROOT/run_<token> (`token`: letters, digits and
    underscores, e.g. secrets.token_hex(6)); ValueError if the token cannot be part of one."""
    if not token or not all(c.isalnum() or c == "_" for c in token) or not token.isascii():
        raise ValueError(f"a run's enclave token is letters, digits and underscores, got {token!r}")
    return f"{ENCLAVE_ROOT}/run_{token}"


# --- the census -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Endpoint:
    """One publisher of a topic as the graph lists it."""

    topic: str
    node: str  # fully qualified name of the node that owns it ("": not known yet)
    gid: str   # the endpoint GID, as hex


def fully_qualified(namespace: str, name: str) -> str:
    """Return /namespace/name (one slash between, none doubled)."""
    return f"{namespace.rstrip('/')}/{name}"


@dataclass
class Findings:
    """What one review of the graph found that is not of the run."""

    #: what makes the run one that cannot be told apart from another graph (in words)
    intruders: list[str] = field(default_factory=list)
    #: other nodes in the run's namespace that publish nothing on its loop topics
    visitors: list[str] = field(default_factory=list)
    #: publishers of loop topics that belong to no node of the run (first seen in this review)
    new_foreign: list[Endpoint] = field(default_factory=list)


class GraphCensus:
    """Tells the run's nodes and publishers from any other on the domain (module docstring).

    `own` are the fully qualified names of every node the run has or will have (bringup's own
    node, the recorder's, the plant's, ...); `mark_started` says which exist so far (a node of
    one of these names seen before the run started it is not the run's); `adopt` takes the
    publishers of the started nodes as the run's own by GID, once each of these names is on the
    graph once. `review` then compares a snapshot with that.

    `enclave`: the run's own enclave (`run_enclave`), which every node the run starts has. A
    node of one of the run's names listed with another enclave is then another graph's even
    when the run has started a node of that name (by names alone, the first seen of the two
    would be taken for the run's); None: names alone tell.
    """

    def __init__(self, namespace: str, own: Iterable[str], topics: Iterable[str],
                 exclusive: Iterable[str] = (), enclave: str | None = None) -> None:
        self.namespace = namespace.rstrip("/") or ""
        self.enclave = enclave
        self.own = set(own)
        self.topics = set(topics)
        self.exclusive = set(exclusive)
        self.started: set[str] = set()
        self.own_gids: set[str] = set()
        self.adopted: set[str] = set()  # nodes whose publishers are known by GID
        #: every foreign publisher of a loop topic seen so far, by GID
        self.foreign: dict[str, Endpoint] = {}

    def mark_started(self, node: str) -> None:
        self.started.add(node)

    def in_namespace(self, node: str) -> bool:
        return node.rsplit("/", 1)[0] == self.namespace

    def adopt(self, nodes: Sequence[str], endpoints: Iterable[Endpoint]) -> None:
        """Take the publishers of every started node that is on the graph exactly once as the
        run's own (by GID); a name listed twice is left to `review` to report."""
        counts = Counter(nodes)
        for endpoint in endpoints:
            if endpoint.node in self.started and counts[endpoint.node] == 1 \
                    and endpoint.gid not in self.foreign:
                self.own_gids.add(endpoint.gid)
                self.adopted.add(endpoint.node)

    def foreign_names(self, nodes: Sequence[str], enclaves: Sequence[str] | None) -> set[str]:
        """The run's names that a node of another enclave has (`enclaves[i]`: the enclave of
        `nodes[i]`, "" while the graph does not know it yet: judged once it does)."""
        if self.enclave is None or enclaves is None:
            return set()
        return {node for node, enclave in zip(nodes, enclaves, strict=True)
                if node in self.own and enclave and enclave != self.enclave}

    def review(self, nodes: Sequence[str], endpoints: Iterable[Endpoint], running: bool,
               enclaves: Sequence[str] | None = None) -> Findings:
        """Compare a snapshot of the graph (every node's fully qualified name, one entry per node,
        with its enclave in `enclaves` if given, and the publishers of the loop's topics) with
        the run; `running`: the loop runs (then a node of another name in the namespace is only
        a visitor unless it publishes on the loop's topics). Intruders are listed once per
        node, in words."""
        found = Findings()
        counts = Counter(nodes)
        foreign_names = self.foreign_names(nodes, enclaves)
        publishing: set[str] = set()
        intruders: dict[str, str] = {}  # node -> why
        for endpoint in endpoints:
            if endpoint.topic not in self.topics or endpoint.gid in self.own_gids or not endpoint.node:
                continue  # (a publisher whose node the graph does not name yet: judged once it does)
            if endpoint.node in self.own:
                if endpoint.node in self.adopted:  # a publisher under one of the run's names, not its
                    intruders.setdefault(endpoint.node, f"a second node named {endpoint.node}")
                continue  # (a started node's own publishers before `adopt`; the names below)
            publishing.add(endpoint.node)
            if endpoint.topic in self.exclusive:
                intruders.setdefault(endpoint.node, f"{endpoint.node} (publishing {endpoint.topic})")
            if endpoint.gid not in self.foreign:
                self.foreign[endpoint.gid] = endpoint
                found.new_foreign.append(endpoint)
        for node, count in sorted(counts.items()):
            if node in self.own:
                if node in foreign_names:  # the run's name in another enclave
                    intruders[node] = (f"a second node named {node}" if running
                                       else f"{node} (not started by this run)")
                elif node not in self.started:
                    intruders.setdefault(node, f"{node} (not started by this run)")
                elif count > 1:
                    intruders[node] = f"a second node named {node}"
            elif self.in_namespace(node) and not running:
                intruders.setdefault(node, f"{node} (not started by this run)")
            elif self.in_namespace(node) and node not in publishing:
                found.visitors.append(node)
        found.intruders = [intruders[node] for node in sorted(intruders)]
        return found


# --- the run's own samples --------------------------------------------------------------------

class SampleStream:
    """The one publisher's stream of stamped samples out of a topic (module docstring).

    `grid` lists the run's sample times [ns], in order; `samples` (sample time -> bytes, a
    fresh dict if not given) receives the stream. `offer(stamp, data, shared, ordered)` files one
    message and returns what it was. `shared`: the topic may carry a publisher that is not the
    run's (then its bytes may be another's); `ordered` (default: `shared`): only the stream's
    next sample time is taken, e.g. for a controller's answers while its input is shared (an
    answer to a foreign measurement is its own message, but not the run's sample). Outcomes:
    "sample" (taken), "repeat" (the bytes of a sample time held: a re-send), "restated" (other
    bytes for a sample time held while the topic is not shared, or that `restatement` says
    restate it: its publisher said it again, e.g. a controller's stale re-send; the first is
    kept), or "foreign" (not the stream's: off
    the grid, out of order while ordered, or other bytes for a sample time held while shared;
    counted in `foreign`).
    """

    def __init__(self, grid: Sequence[int], samples: dict[int, bytes] | None = None,
                 restatement: Callable[[bytes], bool] | None = None) -> None:
        self.index = {stamp: k for k, stamp in enumerate(grid)}
        #: tells a message that says a sample time again from a new one (a controller's stale
        #: re-send of its last answer): such a copy is "restated" even while shared
        self.restatement = restatement
        self.samples: dict[int, bytes] = {} if samples is None else samples
        self.next_index = 0   # the grid index after the newest sample taken
        self.newest: int | None = None
        self.foreign = 0
        #: sample times that came twice with different bytes while the topic was shared, the
        #: second copy while the first was the newest: which one is the run's cannot be told
        self.ambiguous: list[int] = []

    def offer(self, stamp: int, data: bytes, shared: bool, ordered: bool | None = None) -> str:
        ordered = shared if ordered is None else ordered
        held = self.samples.get(stamp)
        if held is not None:
            if held == data:
                return "repeat"
            if not shared or (self.restatement is not None and self.restatement(data)):
                return "restated"
            if stamp == self.newest:
                self.ambiguous.append(stamp)
            self.foreign += 1
            return "foreign"
        k = self.index.get(stamp)
        if k is None or (ordered and k != self.next_index):
            self.foreign += 1
            return "foreign"
        self.samples[stamp] = data
        if k >= self.next_index:
            self.next_index = k + 1
            self.newest = stamp
        return "sample"


def owner_text(pid: int, namespace: str, out: str) -> str:
    """The words a domain lock holds about its bringup."""
    return f"bringup pid {pid} (namespace {namespace}, writing {out})"

