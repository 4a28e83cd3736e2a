"""numba's ``njit`` as the compiled kernels use it (:mod:`path_tracking_mpc.mpc_kernels`,
:mod:`sim_plant._kernels`): ``jit`` (cached on disk, no GIL), ``AVAILABLE`` and ``IMPORT_ERROR``.

numba is optional (pip extra "fast"): without it ``AVAILABLE`` is False, ``jit`` leaves a function
as it is, and the MPC and the plants warn and run their references. Only the kernel modules
import this one, and only when compiled code is asked for.
"""

from __future__ import annotations

try:
    from numba import njit
except ImportError as exc:  # pragma: no cover - depends on the environment
    AVAILABLE = False
    IMPORT_ERROR: ImportError | None = exc

    def njit(*_args, **_kwargs):
        return lambda f: f
else:
    AVAILABLE = True
    IMPORT_ERROR = None

jit = njit(cache=True, nogil=True)
