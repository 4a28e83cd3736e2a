"""The one error of bad input: :class:`ConfigError` (``ptmpc`` turns it into one line on stderr
and exit code 2). It lives here, below every other module, so that the input checks of
:mod:`path_tracking_mpc.file_guard` and the parameter schema of :mod:`path_tracking_mpc.config`
(which re-exports it) raise the same class.
"""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A parameter file or value, a track file, an input file or an argument is invalid; the
    message names the key, the file or the argument."""
