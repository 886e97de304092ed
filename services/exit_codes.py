"""The ``flsight`` command's exit codes, one meaning each (README "Exit codes" lists them).

A script or a systemd unit tells from the code alone what went wrong: bad settings, an input it cannot
read, a router it cannot reach, or a run that ended without every result. A stop signal replaces OK and
INCOMPLETE (the run ended because it was asked to), never CONFIG, BAD_INPUT or NO_ROUTER, which say more
(services.cli.main). A requested stop is not called a success (0): a script must tell a recording that
ran its --duration from one cut short; systemd units list 143 in SuccessExitStatus.
"""

from __future__ import annotations

__all__ = ["OK", "INCOMPLETE", "CONFIG", "BAD_INPUT", "NO_ROUTER", "INTERRUPTED", "TERMINATED"]

OK = 0  # everything asked for was done
INCOMPLETE = 1  # it ran, but did not finish: a demo or a process run that did not catch up, an empty map
CONFIG = 2  # bad arguments or settings (argparse's own code), or a missing map database: nothing ran
BAD_INPUT = 3  # an input recording it cannot read (missing, damaged, truncated, unknown format): what was
# whole before the damage was used, and one line names the file, the byte offset and the reason
NO_ROUTER = 4  # no Zenoh router answered within the connect timeout (--connect-timeout, default 5 s)
INTERRUPTED = 130  # SIGINT (Ctrl-C): 128 + 2, as a shell reports it
TERMINATED = 143  # SIGTERM (systemd stop): 128 + 15
