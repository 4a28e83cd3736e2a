"""The fault matrix tells a node whose teardown hung in rclpy (its shutdown bound cut it, exit 1)
from a node that failed: ``fault_checks.teardown_hung`` on the node's log, and
``FaultMatrix._clean``, which accepts the first, names it, and fails on the second."""

from __future__ import annotations

from path_tracking_mpc.studies.fault_checks import teardown_hung
from path_tracking_mpc.studies.faults import FaultMatrix

# the shape of the plant's log in the 2026-12-21 CI run (recorder_disk_full), paths shortened
HUNG = """\
[INFO] [1797887035.799482263] [plant_simulator]: scenario 'normal' (1500.0 m, duration 16.00 s)
[INFO] [1797887036.062385098] [plant_simulator]: running
[INFO] [1797887036.717195279] [plant_simulator]: stopped: 332 steps, 333 measurement publications
Timeout (0:00:06)!
Thread 0x00007f9c77fff6c0 (most recent call first):
  File "/ci/path_tracking_mpc/ros/node.py", line 216 in watch
  File "/usr/lib/python3.11/threading.py", line 982 in run
  File "/usr/lib/python3.11/threading.py", line 1045 in _bootstrap_inner
  File "/usr/lib/python3.11/threading.py", line 1002 in _bootstrap

Thread 0x00007f9c8ce484c0 (most recent call first):
  File "/ci/.venv/lib/python3.11/site-packages/rclpy/node.py", line 1965 in destroy_node
  File "/ci/path_tracking_mpc/nodes/plant_simulator.py", line 417 in destroy_node
  File "/ci/path_tracking_mpc/ros/node.py", line 109 in spin
  File "/ci/path_tracking_mpc/nodes/plant_simulator.py", line 421 in main
  File "/ci/path_tracking_mpc/nodes/plant_simulator.py", line 425 in <module>
  File "<frozen runpy>", line 88 in _run_code
  File "<frozen runpy>", line 198 in _run_module_as_main
"""


def test_a_teardown_hung_in_rclpy_is_recognized():
    assert teardown_hung(HUNG)


def test_a_hang_in_our_own_code_is_not_a_teardown_hang():
    rclpy_frame = '  File "/ci/.venv/lib/python3.11/site-packages/rclpy/node.py", line 1965 in destroy_node\n'
    ours = HUNG.replace(rclpy_frame, "")
    assert not teardown_hung(ours)  # the top frame is the plant's destroy_node (wait_acked etc.)


def test_a_hang_while_running_is_not_a_teardown_hang():
    loop = ('  File "/ci/path_tracking_mpc/ros/node.py", line 180 in spin_until_shutdown\n'
            '  File "/ci/path_tracking_mpc/ros/node.py", line 78 in spin\n')
    # an rclpy teardown call made while the loop runs (a callback destroying a publisher)
    running = HUNG.replace('  File "/ci/path_tracking_mpc/ros/node.py", line 109 in spin\n', loop)
    assert not teardown_hung(running)


def test_a_hang_in_an_rclpy_call_that_is_not_teardown_is_not_one():
    acked = HUNG.replace("rclpy/node.py\", line 1965 in destroy_node",
                         "rclpy/publisher.py\", line 90 in wait_for_all_acked")
    assert "wait_for_all_acked" in acked
    assert not teardown_hung(acked)


def test_a_python_traceback_or_no_dump_is_not_a_teardown_hang():
    crashed = HUNG.replace("Timeout (0:00:06)!",
                           "Traceback (most recent call last):\nValueError: x\nTimeout (0:00:06)!")
    assert not teardown_hung(crashed)
    assert not teardown_hung(HUNG.split("Timeout (")[0])
    assert not teardown_hung("")


class _Run:
    def __init__(self, logs: dict[str, str]):
        self.logs = logs

    def log(self, node=None) -> str:
        return self.logs.get(node, "")


def _matrix() -> FaultMatrix:
    m = FaultMatrix.__new__(FaultMatrix)  # _clean reads no scenario
    m._hung_teardowns = set()
    return m


def test_clean_accepts_and_names_a_hung_teardown_and_fails_any_other_exit_1():
    m = _matrix()
    codes = {"bag_recorder": 3, "plant_simulator": 1, "mpc_controller": 0}
    assert m._clean(_Run({"plant_simulator": HUNG}), {"exit_codes": codes}, except_node="bag_recorder")
    assert m._hung_teardowns == {"plant_simulator"}
    m = _matrix()
    assert not m._clean(_Run({"plant_simulator": "[ERROR] something broke\n"}), {"exit_codes": codes},
                        except_node="bag_recorder")
    assert not m._hung_teardowns
    # exit 2 (a bad configuration) is never a teardown, whatever the log says
    assert not _matrix()._clean(_Run({"plant_simulator": HUNG}), {"exit_codes": {"plant_simulator": 2}})
    assert not _matrix()._clean(_Run({}), {"exit_codes": {}})
