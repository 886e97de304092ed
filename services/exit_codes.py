"""The ``flsight`` command's exit codes, one meaning each (README "Exit codes" lists them).

A script or a systemd unit tells from the code alone what went wrong: bad settings, an input it cannot
read, a router it cannot reach, or a run that ended without every result.
"""

from __future__ import annotations

__all__ = ["OK", "INCOMPLETE", "CONFIG", "BAD_INPUT", "NO_ROUTER", "INTERRUPTED", "TERMINATED"]

OK = 0  # everything asked for was done
INCOMPLETE = 1  # it ran, but did not finish: a demo or a process run that did not catch up, an empty map
CONFIG = 2  # bad arguments or settings (argparse's own code), or a missing database: nothing ran
BAD_INPUT = 3  # an input file it cannot read (damaged, truncated, unknown format): what was whole is kept
NO_ROUTER = 4  # no Zenoh router answered within the connect timeout
INTERRUPTED = 130  # SIGINT (Ctrl-C): 128 + 2, as a shell reports it
TERMINATED = 143  # SIGTERM (systemd stop): 128 + 15
