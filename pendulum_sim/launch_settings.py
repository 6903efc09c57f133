"""What launch/afsmc.launch.py starts for its arguments, as plain data (no launch import).

    node_settings(plant, mode, autostart, use_sim_time) -> {executable: parameter overrides}

`plant` sim starts the simulated plant in `mode`, and the controller subscribes joint_states
reliably (no sample of a lockstep run lost); none starts none (a rig's driver publishes
joint_states): the controller subscribes best effort (it matches a sensor-data driver), and
the reference takes its time from the measurements' stamps (time_source joint_states), so
that no /clock is needed. `use_sim_time` auto puts the reference on the simulated plant's
/clock (false without a plant) and leaves the controller on the system clock: it answers each
measurement at its stamp and needs no /clock; true or false sets both.
"""

from __future__ import annotations

PLANTS = ("sim", "none")
MODES = ("lockstep", "realtime")
BOOLEANS = ("true", "false")
SIM_TIME = ("auto", "true", "false")
LOG_LEVELS = ("debug", "info", "warn", "error", "fatal")


def choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return `value` (lower case) if it is one of `choices`; ValueError naming the argument
    and what it takes otherwise."""
    text = value.strip().lower()
    if text not in choices:
        raise ValueError(f"launch argument {name}:={value!r} must be one of {', '.join(choices)}")
    return text


def node_settings(plant: str, mode: str, autostart: str, use_sim_time: str) -> dict[str, dict]:
    """Return {executable: parameter overrides} of the nodes the launch arguments start."""
    plant = choice("plant", plant, PLANTS)
    mode = choice("mode", mode, MODES)
    start = {"autostart": choice("autostart", autostart, BOOLEANS) == "true"}
    sim_time_choice = choice("use_sim_time", use_sim_time, SIM_TIME)
    sim_time = {"auto": plant == "sim", "true": True, "false": False}[sim_time_choice]
    nodes: dict[str, dict] = {}
    if plant == "sim":
        nodes["pendulum_sim"] = {**start, "mode": mode}
    nodes["afsmc_controller"] = {**start, "use_sim_time": sim_time_choice == "true",
                                 "joint_states_reliability": "reliable" if plant == "sim"
                                 else "best_effort"}
    nodes["orbit_reference"] = {**start, "use_sim_time": sim_time,
                                "time_source": "clock" if plant == "sim" else "joint_states"}
    return nodes
