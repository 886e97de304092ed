"""Command-line entry of a service process: ``python -m services.<name> [--deploy YAML] [flags]``.

Argument parsing lives only here; the service itself takes ready settings (``main(settings)``).
:func:`parse_settings` is what a service process does with its command line before it runs, and the
launcher calls the same function on the same arguments to check every service before it starts any.
A configuration error ends the process with :data:`CONFIG_ERROR_EXIT` (2), which the launcher does not
restart: the same settings would fail the same way.

A service process (:func:`service_main` on its own command line) ends with ``os._exit`` once the service
has returned, after flushing its log and standard streams: by then the service has closed its stores and
its Zenoh session (:meth:`~services.common.service.Service.run`) and every thread it started is a daemon,
so what the interpreter's own finalization would add is only its time, 0.3-0.9 s a process (measured
from a service's ``stopped`` line to its exit, 2-core VM), which a lockstep run waits for at its end.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

from schemas.errors import ConfigError, FlsightError

from .config import ServiceSettings, add_common_flags, load_settings

__all__ = ["service_main", "setup_logging", "parse_settings", "CONFIG_ERROR_EXIT"]

# a service whose settings are bad exits with this; anything else a service returns is not 2
CONFIG_ERROR_EXIT = 2


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        force=True,
    )


class _Parser(argparse.ArgumentParser):
    """An argument error is a :class:`ConfigError` (argparse would print and exit)."""

    def error(self, message: str) -> NoReturn:
        raise ConfigError(f"command line: {message}\n{self.format_usage().rstrip()}")


def parse_settings(name: str, settings_cls: type[ServiceSettings], argv: Sequence[str]) -> ServiceSettings:
    """The settings of service ``name`` from its command line (``--deploy``, flags, ``--cfg``).

    Raises :class:`ConfigError` naming the file, the field and the value (or the bad argument).
    """
    parser = _Parser(prog=f"python -m services.{name}", description=settings_cls.__doc__)
    add_common_flags(parser)
    args = parser.parse_args(list(argv))
    return load_settings(settings_cls, name, args)


def service_main(
    name: str,
    settings_cls: type[ServiceSettings],
    main: Callable[[ServiceSettings], int],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse the settings of service ``name`` (``argv``, default this process's command line), run
    ``main`` and return its exit code (see the module doc for the codes). With ``argv`` None this is the
    process's own entry: it ends the process with that code instead of returning (module doc)."""
    code = _service_main(name, settings_cls, main, sys.argv[1:] if argv is None else argv)
    if argv is None:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _service_main(
    name: str,
    settings_cls: type[ServiceSettings],
    main: Callable[[ServiceSettings], int],
    argv: Sequence[str],
) -> int:
    try:
        settings = parse_settings(name, settings_cls, argv)
    except FlsightError as exc:
        print(f"{name}: {exc}", file=sys.stderr, flush=True)
        return CONFIG_ERROR_EXIT
    setup_logging(settings.log_level)
    try:
        code = main(settings)
    except ConfigError as exc:  # a setting only the service's setup can check (a file it must open)
        logging.getLogger(f"flsight.{name}").error("configuration error: %s", exc)
        return CONFIG_ERROR_EXIT
    except FlsightError as exc:
        logging.getLogger(f"flsight.{name}").error("%s", exc)
        return 1
    # 2 means "bad configuration" to the launcher (not restarted); a service never claims it at run time
    return 1 if code == CONFIG_ERROR_EXIT else code
