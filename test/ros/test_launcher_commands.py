"""The launcher's command lines (no DDS): ``--compose`` gives each composed node its own ``-p``
items, and no node another's."""

from __future__ import annotations

from path_tracking_mpc.stack.processes import CONTAINER, container_command, node_command
from path_tracking_mpc.stack.launcher import LOOP_CHAIN
from path_tracking_mpc.ros.params import node_parameter_values


def test_the_container_gives_each_node_its_own_parameters(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    mpc:\n      weight_lateral: 3.0\n")
    extra = {"plant_simulator": ["lockstep:=false", "min_subscribers:=3"],
             "condition_classifier": ["min_subscribers:=1"],
             "mpc_controller": ["min_subscribers:=2", "fault_qp_fail_from:=4.5"],
             "bag_recorder": ["output_dir:=/elsewhere"]}
    cmd = container_command(params, extra)
    assert cmd[1:3] == ["-m", CONTAINER[1]] and "__node:=" not in " ".join(cmd)  # no rename of all three
    got = {name: node_parameter_values(name, cmd) for name in LOOP_CHAIN}
    assert got["plant_simulator"]["lockstep"] is False and got["plant_simulator"]["min_subscribers"] == 3
    assert got["condition_classifier"]["min_subscribers"] == 1
    assert got["mpc_controller"]["min_subscribers"] == 2
    assert got["mpc_controller"]["fault_qp_fail_from"] == 4.5
    assert "lockstep" not in got["mpc_controller"] and "fault_qp_fail_from" not in got["plant_simulator"]
    assert all(v["use_sim_time"] is False and v["mpc.weight_lateral"] == 3.0 for v in got.values())
    assert "output_dir" not in " ".join(cmd)  # only the loop chain's items
    # one process per node: the same values, by the node's own command
    for name in LOOP_CHAIN:
        own = node_parameter_values(name, node_command("m", name, params, extra[name]))
        assert {k: own[k] for k in ("min_subscribers",)} == {k: got[name][k] for k in ("min_subscribers",)}
