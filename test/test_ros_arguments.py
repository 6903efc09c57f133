"""A node's command line read in plain Python (afsmc_common.ros_arguments): which params-file
entries reach a node, what a file rcl would refuse gets instead, what does not reach the node."""

from __future__ import annotations

import pytest

from afsmc_common.ros_arguments import (
    ArgumentError,
    CommandLine,
    check_value_types,
    node_key_matches,
    read_params_file,
    ros_argument_tokens,
)

CONTROLLER = "/pendulum/afsmc_controller"


@pytest.mark.parametrize("key, matches", [
    ("/**", True), ("/pendulum/afsmc_controller", True), ("pendulum/afsmc_controller", True),
    ("/pendulum/*", True), ("/*/afsmc_controller", True), ("/**/afsmc_controller", True),
    ("afsmc_controller", False),  # means /afsmc_controller: a node without namespace
    ("/pendulum/orbit_reference", False), ("/rig/afsmc_controller", False), ("/*", False),
    ("/pendulum/afsmc", False),
])
def test_node_keys_address_nodes_as_rclpy_matches_them(key, matches):
    assert node_key_matches(key, CONTROLLER) is matches


def test_ros_argument_sections_are_read_and_nothing_else():
    argv = ["node", "--out", "x", "--ros-args", "-p", "a:=1", "--", "-p", "b:=2", "--ros-args",
            "--params-file", "f.yaml"]
    assert ros_argument_tokens(argv) == ["-p", "a:=1", "--params-file", "f.yaml"]


def test_a_params_file_is_read_as_rcl_nests_it(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n"
                    "pendulum:\n  afsmc_controller:\n    ros__parameters:\n"
                    "      surface_slope: 12.5\n      nominal:\n        a: 0.2\n")
    assert read_params_file(path) == {
        "/**": {"use_sim_time": True},
        "pendulum/afsmc_controller": {"surface_slope": 12.5, "nominal.a": 0.2}}
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert read_params_file(empty) == {}


@pytest.mark.parametrize("text, reason", [
    (None, "does not exist"),
    ("a: [b\n", "is not YAML"),
    ("- 1\n- 2\n", "must map node names"),
    ("/**:\n  x: 1\n", "must be a mapping holding ros__parameters"),
    ("/**:\n  ros__parameters: 3\n", "ros__parameters must be a mapping"),
    ("/**:\n  ros__parameters:\n    centres: [-2, -1.0, 0.0]\n", "line 3: the array [-2, -1.0, 0.0] "
                                                                "mixes integers and doubles"),
])
def test_a_params_file_no_node_can_use_gets_one_line(tmp_path, text, reason):
    path = tmp_path / "p.yaml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ArgumentError) as caught:
        read_params_file(path)
    assert reason in str(caught.value) and str(path) in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("text", ["[1.0, 2.0]", "[1, 2]", "[1e3, 2.5]", "[true, false]", "['1', 2.0]",
                                  "2", "[]", "{a: [1, 2]}"])
def test_arrays_of_one_type_pass_the_type_check(text):
    check_value_types(text, "-p x")  # rcl takes each: no ArgumentError


@pytest.mark.parametrize("text", ["[1.0, 2]", "[-2, -1.0]", "{a: [0.05, 0, 0]}", "[1, 2.5e-3]"])
def test_arrays_mixing_integers_and_doubles_are_refused_with_the_fix(text):
    with pytest.raises(ArgumentError, match=r"mixes integers and doubles.*decimal point"):
        check_value_types(text, "-p x")


def test_the_command_line_says_what_does_not_reach_the_node(tmp_path):
    other = tmp_path / "other.yaml"
    other.write_text("wrong_node:\n  ros__parameters:\n    surface_slope: 3.0\n")
    mine = tmp_path / "mine.yaml"
    mine.write_text(f"{CONTROLLER}:\n  ros__parameters:\n    surface_slop: 3.0\n    surface_slope: 4.0\n"
                    "/**:\n  ros__parameters:\n    frequency: 1.0\n")
    declared = {"surface_slope", "use_sim_time"}.__contains__

    alone = CommandLine.parse(["x", "--ros-args", "--params-file", str(other)])
    with pytest.raises(ArgumentError) as caught:
        alone.check(CONTROLLER, declared)
    text = str(caught.value)
    assert f"no entry for {CONTROLLER}" in text and "wrong_node" in text and "/**" in text

    both = CommandLine.parse(["x", "--ros-args", "--params-file", str(other), "--params-file", str(mine),
                              "-p", "use_sim_time:=false", "-p", "gain:=2.0", "-p", "other_node:gain:=1.0"])
    warnings = both.check(CONTROLLER, declared)
    assert any(str(other) in w and "sets nothing here" in w for w in warnings)
    # the node-specific entry's unknown name is warned; the wildcard entry's (frequency) is not,
    # nor a rule for another node
    assert any(f"sets surface_slop, which {CONTROLLER} does not declare" in w for w in warnings)
    assert not any("frequency" in w for w in warnings)
    assert any(w.startswith("-p gain:") for w in warnings) and len(warnings) == 3
    assert both.given_names(CONTROLLER) == {"surface_slop", "surface_slope", "frequency", "use_sim_time",
                                            "gain"}

    nothing = CommandLine.parse(["x"])
    assert nothing.check(CONTROLLER, declared) == []
