"""Imports a service process makes at its start, not when its modules are imported.

The launcher checks every service's settings before it starts any (:meth:`Launcher.check_settings
<services.common.launcher.Launcher.check_settings>`), which imports each service's module in the launching
process. A heavy library a module needs only at run time would make that check pay its import too:
filterpy (which imports scipy.stats) about 1 s of CPU, scipy.optimize about 0.4 s (2-core development VM).
Such a module registers the library here (:func:`import_at_start`) and imports it where it uses it; a
service process imports every registered library at its start (:func:`import_deferred`, called by
:meth:`Service.run <services.common.service.Service.run>` before ``setup``), so the first ping does not
wait for it and the process is up only once it is loaded, as with a module-level import.
"""

from __future__ import annotations

import importlib

__all__ = ["import_at_start", "import_deferred"]

_DEFERRED: list[str] = []


def import_at_start(module: str) -> None:
    """Register ``module`` (a dotted name) to be imported when a service process starts."""
    if module not in _DEFERRED:
        _DEFERRED.append(module)


def import_deferred() -> list[str]:
    """Import every registered module (in registration order); returns their names."""
    for name in _DEFERRED:
        importlib.import_module(name)
    return list(_DEFERRED)
