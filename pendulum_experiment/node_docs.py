"""Write the nodes' params files and their reference page from the parameter tables.

    python -m pendulum_experiment.node_docs      # rewrites config/<node>.yaml and docs/nodes.md

The tables (PARAMETERS in each <package>/node_parameters.py, no ROS import) are the one place a
parameter is declared; the files this writes are derived from them, and test/test_nodes.py
checks that they agree.
"""

from __future__ import annotations

from pathlib import Path

from afsmc_common import contract
from afsmc_common.parameters import ParameterSpec, params_file_text
from afsmc_controller import node_parameters as controller_parameters
from pendulum_sim import node_parameters as plant_parameters
from upo_planner import node_parameters as reference_parameters

ROOT = Path(__file__).resolve().parent.parent

_INTRO = """\
# The ROS 2 nodes

Three nodes, each a thin rclpy wrapper over the core (`ros2 run afsmc_pendulum <node>`; all three
with `ros2 launch afsmc_pendulum afsmc.launch.py` on a ROS install). They run in the namespace
`/pendulum` unless remapped (`--ros-args -r __ns:=/other`); topic names are relative, `/clock`
is absolute. Units are SI (REP 103); stamps are whole nanoseconds.

{topics}

- **pendulum_sim** (`pendulum_sim/node.py`): `mode` lockstep publishes t_k, waits for the
  command stamped t_k, integrates one period, publishes t_k+1 (deterministic: the same numbers as
  `simulate`); realtime steps on a wall-clock timer with the newest command held. Before the
  first command it re-publishes t0 every 0.1 s, so the nodes can start in any order. A missing
  lockstep command is held after `lockstep_timeout` (counted, warned): no deadlock. A plant that
  sees another node of its own name on the domain before its first command exits with status 3
  (the controller would answer both). The
  `sensor.*` and `actuator.*` parameters model the rig (encoder counts, noise, delay, angle
  only; actuator range, rate and lag); default ideal.
- **afsmc_controller** (`afsmc_controller/node.py`): one command per measurement, against the
  reference at the measurement's stamp (a window sample exactly, or interpolated between two)
  from a window that covers it, never another; nothing until one does. It latches onto one
  publisher of joint_states and one of reference (told apart by their messages' publication
  sequence numbers); a time base opens on two samples that agree, so one stray message never
  takes over. NaN/inf, other-joint, empty or mismatched, backwards, far-ahead and foreign
  measurements, and malformed, out-of-bounds and foreign windows are rejected and counted per
  kind on controller_state; gains and output limits change live (checked by building an
  AfsmcConfig; a refusal gives its reason). A watchdog commands delta_l = 0 before
  `watchdog_timeout` (steady time) passes with nothing answered and resumes on the next
  measurement, on its time base. Services `~/enable_output` (std_srvs/SetBool) and
  `~/reset_adaptation` (std_srvs/Trigger). See docs/rig.md.
- **orbit_reference** (`upo_planner/reference_node.py`): windows of any OrbitReference
  (`reference_from_spec`) from the ROS clock rounded down to the sample grid, every
  `publish_period` and whenever the clock passes the middle of the last window. The windows
  never go back on a foreign /clock (another graph, a bag played, 10 Hz of t = 0): a /clock
  behind the newest one taken is ignored and counted while the forward stream goes on; it is
  taken as a restart (a plant restarted from t0) once no /clock was taken for
  `clock_restart_after` s of wall time, which must exceed the longest gap of the plant's /clock
  (`clock_period`, `lockstep_timeout`). Every reference is checked before it streams (at start
  and on a live switch) against |phi_d| <= 20 rad, |phi_dot_d| <= 200 rad/s, |phi_ddot_d| <=
  1e4 rad/s^2 over its blend and first window, and refused with the value and bound; a window
  that still leaves them is not published, and the node goes back to the reference and
  parameters before the last switch. No callback error ends it (counted and warned); its last
  log line counts windows and /clock messages by kind.

All three are lifecycle nodes (`ros2 lifecycle nodes`, `get`, `set`; afsmc_common/managed.py):
configure builds the node's core from its parameters (a value the core refuses fails the
transition with the reason, logged), activate arms its publishers (the controller answers
measurements, the plant publishes its first sample, the reference streams), deactivate stops
that (the controller sends delta_l = 0 first), cleanup drops the core. `autostart` (default
true) configures and activates a node as it starts; with `autostart:=false` it starts
unconfigured and waits for `ros2 lifecycle set <node> configure`, then `activate`. The
controller's `~/enable_output` stays beside the lifecycle as a mute inside the active state:
false answers every measurement with delta_l = 0 while the law and its observer keep running
(delta_l_raw shows what it would send), so that true resumes without a transient; deactivate
instead answers nothing. Each node publishes its status on `/diagnostics`
(diagnostic_msgs/DiagnosticArray) once a second: the controller's watchdog (ERROR while stale),
rejections by kind and P_hat; the plant's steps, late share and command latency; the
reference's windows and clock verdicts; the recorder's counts and drops.

The reference runs on the plant's /clock (use_sim_time true unless given); the plant and the
controller run on system time: the controller answers each measurement at its stamp and
subscribes no /clock (with use_sim_time true it would, for its /diagnostics stamps only). A
callback that raises does not end a node: the error is logged in one line (then at most every
5 s, with the count) and the node goes on; rclpy's own /clock subscription raises on a /clock
before t = 0, which would otherwise end every node on sim time.

Exit status of every node: 0 after SIGINT or SIGTERM; 2 for a command line or start-up
parameters it cannot run with, with one line on stderr that names the mistake, before the node
publishes anything: a params file that is missing, not YAML, or mixes integers and doubles in
one array (`[-2, -1.0]`: write `-2.0`); params files none of which has an entry for the node
(entries are matched as rcl matches them: `/**`, `/pendulum/*`, `/pendulum/afsmc_controller`;
a bare `afsmc_controller` means a node without namespace); a value of the wrong type, an empty
array (`-p "centres:=[]"`, which ROS cannot type), a value outside the range below or refused by
the node's own checks; 1 when the teardown hangs. Warned, not refused: a params file with no
entry for the node beside another that has one, and a parameter the node does not declare set
by `-p` or by an entry that names the node itself (a typo such as `surface_slop`).

The defaults below are the `config/<node>.yaml` params files (`--ros-args --params-file`).
"""


def _topics_table() -> str:
    rows = ["| topic | type and content | from -> to | QoS |", "|---|---|---|---|"]
    rows += [f"| `{t.name}` | {t.type.replace('/msg/', '/')}: {t.content} | {t.publisher} -> "
             f"{t.subscribers} | {t.qos.describe()}{'; ' + t.qos_note if t.qos_note else ''} |"
             for t in contract.TOPICS]
    return "\n".join(rows)


def _tables() -> list[tuple[str, str, tuple[ParameterSpec, ...]]]:
    return [("pendulum_sim", "the simulated pendulum, Eq. 1", plant_parameters.PARAMETERS),
            ("afsmc_controller", "the AFSMC law, Eqs. 3, 4, 6 and the adaptation law",
             controller_parameters.PARAMETERS),
            ("orbit_reference", "the streamed reference windows", reference_parameters.PARAMETERS)]


def _value(spec: ParameterSpec) -> str:
    if spec.kind == "double_array":
        return "[" + ", ".join(repr(float(v)) for v in spec.default) + "]"
    if spec.kind == "string":
        return f'"{spec.default}"'
    if spec.kind == "bool":
        return "true" if spec.default else "false"
    return repr(spec.default)


def nodes_markdown() -> str:
    """Return docs/nodes.md: the topic contract and every node's parameter table."""
    lines = [_INTRO.format(topics=_topics_table())]
    for name, _what, table in _tables():
        lines += [f"## {name} parameters", "",
                  "| name | type | default | unit | range | live | description |",
                  "|---|---|---|---|---|---|---|"]
        for spec in table:
            bounds = ""
            if spec.minimum is not None or spec.maximum is not None:
                low = "-inf" if spec.minimum is None else repr(spec.minimum)
                high = "inf" if spec.maximum is None else repr(spec.maximum)
                bounds = f"[{low}, {high}]"
            text = spec.description + (f" (one of {', '.join(spec.choices)})" if spec.choices else "")
            lines.append(f"| `{spec.name}` | {spec.kind} | `{_value(spec)}` | {spec.unit} | {bounds} | "
                         f"{'no' if spec.read_only else 'yes'} | {text.replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines)


def params_file(name: str, what: str, table: tuple[ParameterSpec, ...]) -> str:
    """Return config/<name>.yaml for one node."""
    header = (f"Parameters of {name} ({what}), with their defaults.\n"
              f"Use: ros2 run afsmc_pendulum {name} --ros-args --params-file config/{name}.yaml\n"
              "Generated from the node's PARAMETERS by `python -m pendulum_experiment.node_docs`;\n"
              "test/test_nodes.py checks that they agree.")
    return params_file_text("/**", table, header)


def expected_files(root: Path = ROOT) -> dict[Path, str]:
    """Return {path: content} of every file derived from the parameter tables."""
    files = {root / "config" / f"{name}.yaml": params_file(name, what, table)
             for name, what, table in _tables()}
    files[root / "docs" / "nodes.md"] = nodes_markdown()
    return files


def main() -> int:
    for path, text in expected_files().items():
        path.write_text(text)
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
