"""Running a node of the stack, and the small helpers the nodes share.

:func:`spin` is every node's ``main``: ``rclpy.init``, build the node (its ``__init__`` declares
and checks the parameters and may raise :class:`~path_tracking_mpc.config.ConfigError`), spin
until SIGINT/SIGTERM or the death of the launcher that started it (:func:`parent_watch`), shut
down. Exit code 0, or 2 for a configuration error, logged once as FATAL naming the parameter.
"""

from __future__ import annotations

import faulthandler
import gc
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ..config import ConfigError
from .params import set_process_args
from . import codecs
from . import interface as iface


def spin(node_class: Callable[[], Any] | Sequence[Callable[[], Any]], node_name: str,
         args: list[str] | None = None) -> int:
    """Run one node, or several composed in this process (a sequence of classes, built in that
    order and spun by one executor: :mod:`~path_tracking_mpc.nodes.loop_container`), see the
    module docstring; returns the process exit code.

    SIGINT and SIGTERM are ours (rclpy's handlers are off, like the recorder's): they only ask
    the loop to stop, so the callback that runs finishes first. Why: rclpy's handler shut the
    context down mid-callback, and a plant stopped that way had published a measurement's
    odometry but not its imu and steering (seen in the ``launcher_sigint`` fault case)."""
    set_process_args(args)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop, signals, on_signal = stop_request()
    parent_gone = parent_watch()

    say_gone = Once(lambda: rclpy.logging.get_logger(node_name).warning(
        "shutting down: the launcher is gone"))

    def on_launcher_gone() -> None:
        # the bound first: logging publishes on /rosout, which can block
        exit_after_timeout()   # no launcher is left to SIGKILL us if the teardown hangs
        stop.set()
        say_gone()

    start_reaper()
    guard_launcher(parent_gone, on_launcher_gone)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    classes = list(node_class) if isinstance(node_class, Sequence) else [node_class]
    nodes: list = []
    executor = None
    try:
        for cls in classes:
            nodes.append(cls())
        # Real-time habit: the start-up objects move out of the collector's way and automatic
        # collection stops, so no collector pause lands inside a control step; a 1 Hz timer
        # collects between steps instead.
        freeze_heap()
        gc.disable()
        nodes[0].create_timer(1.0, gc.collect, clock=steady_clock())
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        spin_until_shutdown(executor, stop=stop, parent_gone=parent_gone)
        # after a SIGTERM looked at for a while (PDEATHSIG_REPARENT_S says why); said before the
        # teardown below, which on rare occasions hangs until SHUTDOWN_TIMEOUT
        if parent_gone(fresh=True, wait_s=PDEATHSIG_REPARENT_S if signal.SIGTERM in signals else 0.0):
            say_gone()
    except ConfigError as exc:
        rclpy.logging.get_logger(node_name).fatal(f"invalid configuration: {exc}")
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        # rclpy can raise from a take/wait that races the shutdown (the context is already
        # down): that is the normal end of the process, not a failure of the node
        if rclpy.ok() and not stop.is_set():
            raise
    finally:
        # The executor lets go of the node's entities before the node destroys them. Why: with
        # the EventsExecutor freed only when spin() returned (after destroy_node), its destructor
        # re-entered a QoS event handler the node had marked for destruction and hung there
        # (a plant's faulthandler traceback: main -> event_handler.__exit__, ~1 in 50-100 runs).
        if executor is not None:
            try:
                for node in nodes:
                    executor.remove_node(node)
                executor.shutdown(timeout_sec=1.0)
            except Exception as exc:  # noqa: BLE001 - shutting down anyway
                print(f"executor shutdown failed: {exc!r}", file=sys.stderr)
            executor = None
        for node in nodes:
            try:
                node.destroy_node()
            except Exception as exc:  # noqa: BLE001 - shutting down anyway
                print(f"destroy_node failed: {exc!r}", file=sys.stderr)
        try:
            rclpy.try_shutdown()
        except RuntimeError:
            pass  # "rcl_shutdown already called": the end we wanted, not a failure
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return 0


def freeze_heap() -> None:
    """Collect once, then move every live object into the collector's permanent generation.
    A node calls it when it has built its working state (the controller from its track and
    profile): the 1 Hz full collection then scans only what came after. Measured: that
    collection took 5.5 ms in a controller holding the aggressive lap's track, longer than the
    ~4 ms a real-time command takes, every second; after this, 0.004 ms."""
    gc.collect()
    gc.freeze()


#: seconds from the shutdown request to a forced exit with tracebacks (launcher grace: 10 s)
SHUTDOWN_TIMEOUT = 6.0

#: ``PTMPC_EXECUTOR=single`` selects rclpy's SingleThreadedExecutor instead of the default
EXECUTOR_ENV = "PTMPC_EXECUTOR"


def make_executor(context=None):
    """The executor every process of the stack spins: rclpy's ``EventsExecutor`` (C++ event
    queue, present in the Jazzy wheel as ``rclpy.experimental``) unless ``PTMPC_EXECUTOR=single``
    or rclpy lacks it, then ``SingleThreadedExecutor``.

    Why: profiled on the lockstep lap, the SingleThreadedExecutor rebuilt its wait set (every
    subscription, timer, service and QoS event handler of the node) in Python for each message,
    which cost more CPU than the MPC. Callbacks run in the same order either way (one thread)."""
    if os.environ.get(EXECUTOR_ENV, "events") != "single":
        try:
            # ROS on use: bags and their analysis load this module without rclpy
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def spin_until_shutdown(executor, poll_s: float = 0.1, stop: StopFlag | None = None,
                        parent_gone: Callable[[], bool] | None = None) -> None:
    """``executor.spin()`` as bounded waits, until ``stop`` is set, ``parent_gone()`` or the context
    shuts down: Jazzy's ``EventsExecutor.spin()`` busy-polls a core (measured ~50 % CPU on an
    idle node), ``spin_once(timeout)`` sleeps until an event (``poll_s`` bounds the reaction)."""
    context = getattr(executor, "context", None)
    while (stop is None or not stop.is_set()) and (
            rclpy.ok(context=context) if context is not None else rclpy.ok()):
        executor.spin_once(timeout_sec=poll_s)
        if parent_gone is not None and parent_gone():
            return


# the launcher's pid in its nodes' environment: ros.interface.PARENT_PID_ENV (ROS-free, the launcher reads it)
PARENT_PID_ENV = iface.PARENT_PID_ENV
#: wall seconds between two looks at the parent pid
PARENT_CHECK_S = 0.2


def parent_watch(check_s: float = PARENT_CHECK_S) -> Callable[[], bool]:
    """``parent_gone()``: True once this process's parent is no longer the launcher named in
    ``PTMPC_PARENT_PID`` (it died: the process was re-parented). The fallback of the launcher's
    ``PR_SET_PDEATHSIG`` (which a parent that dies between fork and prctl escapes, and which
    exists on Linux only). Without the variable (a node started by hand, by ``ros2 launch``)
    always False. Looks at most every ``check_s`` seconds (it is called per executor event), or
    now with ``parent_gone(fresh=True)``; ``wait_s`` > 0 keeps looking that long (see
    :data:`PDEATHSIG_REPARENT_S`)."""
    want = os.environ.get(PARENT_PID_ENV, "")
    if not want.isdigit():
        return lambda fresh=False, wait_s=0.0: False
    pid = int(want)
    state = {"next": 0.0, "gone": False}

    def parent_gone(fresh: bool = False, wait_s: float = 0.0) -> bool:
        now = time.monotonic()
        if not state["gone"] and (fresh or now >= state["next"]):
            state["next"] = now + check_s
            state["gone"] = os.getppid() != pid
        t_end = now + wait_s
        while not state["gone"] and time.monotonic() < t_end:
            time.sleep(0.02)
            state["gone"] = os.getppid() != pid
        return state["gone"]

    return parent_gone


def guard_launcher(parent_gone: Callable[..., bool], on_gone: Callable[[], None],
                   check_s: float = PARENT_CHECK_S) -> threading.Thread | None:
    """Watch ``parent_gone`` from a daemon thread and call ``on_gone()`` once when the launcher is
    gone (None, and no thread, without ``PTMPC_PARENT_PID``). Why a thread: the main loop looks
    between executor waits, and a wait or a teardown that hangs (rare, in rclpy) never looks
    again; a fault run saw such a node outlive a SIGKILLed launcher. ``on_gone`` sets the stop
    request and arms :func:`exit_after_timeout`, which needs no Python thread to fire."""
    if not os.environ.get(PARENT_PID_ENV, "").isdigit():
        return None

    def watch() -> None:
        while not parent_gone(fresh=True):
            time.sleep(check_s)
        on_gone()

    thread = threading.Thread(target=watch, name="launcher_watch", daemon=True)
    thread.start()
    return thread


def exit_after_timeout(timeout_s: float | None = None) -> None:
    """Bound a shutdown: ``timeout_s`` (default :data:`SHUTDOWN_TIMEOUT`) from now every thread's
    traceback goes to stderr (the node's log) and the process exits with code 1. faulthandler's
    timer is a C thread: it fires while the interpreter is stuck. Re-arming restarts the count.

    And :data:`ALARM_AFTER_S` later a SIGALRM at its default action ends the process (exit by
    signal 14). Why: the interpreter's finalization disarms faulthandler, and what runs after it
    (the DDS library's static destructors) can hang: a fresh-clone CI run had a controller that
    logged the launcher's death, then outlived it by more than 10 s. Nothing here handles SIGALRM."""
    timeout_s = SHUTDOWN_TIMEOUT if timeout_s is None else timeout_s
    faulthandler.dump_traceback_later(timeout_s, exit=True)
    if hasattr(signal, "alarm"):
        signal.alarm(math.ceil(timeout_s + ALARM_AFTER_S))


#: seconds after the faulthandler timer that the SIGALRM falls (:func:`exit_after_timeout`)
ALARM_AFTER_S = 1.0
#: seconds after the SIGALRM that the reaper (:func:`start_reaper`) SIGKILLs from outside
KILL_AFTER_S = 1.0

def proc_stat(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (index 0 the state, 1 the parent pid,
    17 the thread count, 19 the start time); None when it cannot be read (gone, not Linux)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


#: the reaper: watches the node's parent pid from outside; once it is no longer the launcher's,
#: sleeps, then SIGKILLs the node (its group when it leads one) if it is still the same process
#: (its start time, field 19 of proc_stat), never a reused pid; exits when the node does. Forks
#: once, so that it is nobody's zombie. A script of its own (python -S, no package import: rclpy
#: would cost it a second); proc_stat inlined
_REAPER = """
import os, sys, time
pid, start, launcher, group = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
wait, check = float(sys.argv[5]), float(sys.argv[6])
if os.fork():
    os._exit(0)
def stat():
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields if fields[19] == start and fields[0] not in ("Z", "X") else None
while True:
    fields = stat()
    if fields is None:
        sys.exit(0)
    if int(fields[1]) != launcher:
        break
    time.sleep(check)
time.sleep(wait)
if stat() is not None:
    try:
        os.killpg(pid, 9) if group else os.kill(pid, 9)
    except OSError:
        pass
"""


def start_reaper(timeout_s: float | None = None, check_s: float = PARENT_CHECK_S) -> bool:
    """The last bound, for a node whose launcher is gone, armed when the node starts (with
    ``PTMPC_PARENT_PID`` only): a small outside process looks at the node's parent pid every
    ``check_s``; once the launcher is gone it waits ``timeout_s`` (default
    :data:`SHUTDOWN_TIMEOUT`) + :data:`ALARM_AFTER_S` + :data:`KILL_AFTER_S`, past every bound
    of :func:`exit_after_timeout`, and SIGKILLs the node with its process group when it leads one
    (the launcher starts every node in its own session: a child it forked goes too).

    Why from the start and from outside: the launcher-death guard is a Python thread of the node,
    and two fresh-clone CI runs had a controller that logged the launcher's death, then was still
    alive 20 s later (19 threads, in a futex wait) with no faulthandler traceback and no SIGALRM
    death: the bounds the guard arms were never armed (the guard waited on a lock a deadlocked
    signal handler held: :class:`StopFlag`). A process that needs nothing of the node is not held
    by whatever holds it. Linux (/proc); False if not started."""
    want = os.environ.get(PARENT_PID_ENV, "")
    pid = os.getpid()
    fields = proc_stat(pid)
    if not want.isdigit() or fields is None:
        return False
    timeout_s = SHUTDOWN_TIMEOUT if timeout_s is None else timeout_s
    try:
        child = subprocess.Popen(
            [sys.executable, "-S", "-c", _REAPER, str(pid), fields[19], want,
             "1" if os.getpgrp() == pid else "0", str(timeout_s + ALARM_AFTER_S + KILL_AFTER_S),
             str(check_s)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True, close_fds=True, env={})
        child.wait(timeout=10.0)   # the fork's parent exits at once; the reaper is init's child
    except (OSError, subprocess.TimeoutExpired):
        return False
    return True


class StopFlag:
    """A stop request that a signal handler may set: ``set()`` and ``is_set()`` as
    ``threading.Event``'s, without its lock (no ``wait``).

    Why: a handler runs between two bytecodes of the main thread, even inside another handler, and
    ``Event.set()`` takes a lock. A launcher SIGKILLed with many threads sends its child a burst of
    SIGTERMs (PR_SET_PDEATHSIG fires each time the child is handed to the next dying thread:
    measured, 7 in 5 ms), and a handler entered while another held that lock waited on it forever,
    and so did the launcher-death guard (a CI controller's traceback; a many-threaded stand-in
    launcher hung 5 of 15 children that way). Assigning a bool needs no lock."""

    __slots__ = ("_set",)

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


def stop_request() -> tuple[StopFlag, list[int], Callable[[int, Any], None]]:
    """:func:`spin`'s stop request, the signals received, and its SIGINT/SIGTERM handler: it
    records the signal, sets the request (no lock: :class:`StopFlag`) and arms
    :func:`exit_after_timeout`. Why the bound: a shutdown that hangs (seen about once in 50-100
    launches) is bounded: SHUTDOWN_TIMEOUT s after SIGINT/SIGTERM every thread's traceback goes to
    the log and the process exits with code 1, before the launcher's SIGKILL."""
    stop, signals = StopFlag(), []

    def on_signal(signum: int, frame: Any) -> None:
        signals.append(signum)
        stop.set()
        exit_after_timeout()

    return stop, signals, on_signal


class Once:
    """Call ``fn`` the first time only (thread-safe): a message two paths may want to say."""

    def __init__(self, fn: Callable[[], None]):
        self._fn, self._lock, self.done = fn, threading.Lock(), False

    def __call__(self) -> None:
        with self._lock:
            if self.done:
                return
            self.done = True
        self._fn()


#: after a SIGTERM, how long to look for the launcher's death before saying it is alive. Why:
#: PR_SET_PDEATHSIG fires when the launcher's thread that started us exits; while its other
#: threads are torn down (a few ms, longer on a busy machine) our parent pid is still its own
PDEATHSIG_REPARENT_S = 1.0


class WallTimer:
    """Monotonic stopwatch (resend periods)."""

    def __init__(self):
        self.t = time.monotonic()

    def reset(self) -> None:
        self.t = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self.t


#: wall seconds a node stopped mid-run waits, in all, for its last samples to be acked
MIDRUN_ACK_WAIT_S = 0.5


def wait_acked(publishers: Iterable[Any], total_s: float = MIDRUN_ACK_WAIT_S) -> None:
    """A node stopped mid-run: let the readers (the recorder, stopped after everybody) take what
    it published before its writers go, never a command the plant applied missing from the bag.
    Bounded as a whole: readers already stopped never ack, and the shutdown must stay well inside
    SHUTDOWN_TIMEOUT."""
    deadline = time.monotonic() + total_s
    for pub in publishers:
        left = deadline - time.monotonic()
        if left <= 0.0:
            break
        try:
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        except Exception:  # noqa: BLE001 - the context may already be down: nothing to wait for
            break


def steady_clock() -> Clock:
    return Clock(clock_type=ClockType.STEADY_TIME)


def parse_or_log(node, msg, parse: Callable[[Any], Any], topic: str, diagnostics=None):
    """``parse(msg)``, or None after logging (and reporting to ``diagnostics``) why a latched
    planning input (track, speed profile) was refused; the node keeps what it had."""
    try:
        return parse(msg)
    except ValueError as exc:
        topic = node.resolve_topic_name(topic)  # the name in the node's namespace, as ros2 topic shows it
        node.get_logger().error(f"invalid {topic}: {exc}; waiting for a valid one")
        if diagnostics is not None:
            diagnostics.error(f"rejected an invalid {topic}")
        return None


def all_finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def same_arrays(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def path_pair_mismatch(track, profile) -> str | None:
    """None when the speed profile ends where the track does (one path), else what to log while
    the matching one is on its way (path_publisher relays the profile, then the track)."""
    end = float(profile.s[-1])
    if abs(end - track.length) > 1e-3 + 1e-9 * track.length:
        return (f"the speed profile ends at {end:.3f} m, the track at {track.length:.3f} m: "
                "waiting for the matching one")
    return None


def take_profile(node, msg) -> bool:
    """A speed profile message into ``node.profile`` (a bad one refused by :func:`parse_or_log`);
    True when it is a new profile, for the node to rebuild on."""
    profile = parse_or_log(node, msg, codecs.profile_from_msg, iface.TOPIC_SPEED_PROFILE, node.diagnostics)
    if profile is None or (node.profile is not None and profile == node.profile):
        return False
    node.profile = profile
    node.get_logger().info(f"speed profile received: {len(profile.s)} points")
    return True


def path_pair_ready(node) -> bool:
    """``node.track`` and ``node.profile`` both there and of one path (:func:`path_pair_mismatch`,
    logged while the matching one is on its way: the node keeps running on the pair it has)."""
    if node.track is None or node.profile is None:
        return False
    mismatch = path_pair_mismatch(node.track, node.profile)
    if mismatch is not None:
        node.get_logger().info(mismatch)
        return False
    return True
