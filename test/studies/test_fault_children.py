"""The fault matrix's launches get SIGINT as from a terminal, wherever the matrix itself runs."""

import signal
import subprocess
import sys

from path_tracking_mpc.studies.faults import _default_sigint

PROBE = "import signal; print(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)"


def test_a_launch_gets_sigint_back_when_the_matrix_runs_with_it_ignored():
    """A shell starts a background job (``ptmpc faults ... &``) with SIGINT ignored, and children
    inherit it: without the reset the launcher_sigint case's signal would never arrive."""
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        inherited = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
        reset = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True,
                               preexec_fn=_default_sigint)
    finally:
        signal.signal(signal.SIGINT, old)
    assert inherited.stdout.strip() == "True"   # the trap the reset avoids
    assert reset.stdout.strip() == "False"
