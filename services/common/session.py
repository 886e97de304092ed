"""The one function that opens a Zenoh session from :class:`~services.common.config.ZenohSettings`."""

from __future__ import annotations

import json

import zenoh

from schemas.errors import FlsightError

from .config import ZenohSettings

__all__ = ["zenoh_config", "open_session", "bounded_client", "TransportError", "NoRouterError"]

# the zenoh config entries that bound a client's connect (zenoh 1.x, DEFAULT_CONFIG.json5: "connect":
# timeout_ms is how long zenoh.open tries the endpoints, -1 for ever; exit_on_failure makes it raise)
CONNECT_TIMEOUT_MS = "connect/timeout_ms"
CONNECT_EXIT_ON_FAILURE = "connect/exit_on_failure"


class TransportError(FlsightError):
    """The Zenoh session could not be opened (bad endpoint, port in use, TLS files missing...)."""


class NoRouterError(TransportError):
    """A client with a bounded connect (:func:`bounded_client`) reached no router in time.

    ``endpoints`` are the ones it tried, ``timeout_s`` how long, ``detail`` zenoh's own text.
    """

    def __init__(self, endpoints: list[str], timeout_s: float, detail: str = "") -> None:
        self.endpoints, self.timeout_s, self.detail = list(endpoints), float(timeout_s), detail
        where = ", ".join(self.endpoints) or "(no endpoint)"
        super().__init__(f"no Zenoh router at {where} after {self.timeout_s:g} s")


def bounded_client(endpoints: list[str], timeout_s: float, **fields) -> ZenohSettings:
    """Client settings whose :func:`open_session` gives up after ``timeout_s`` seconds (raising
    :class:`NoRouterError`) instead of retrying for ever, as a service does for its launcher's router.
    ``fields`` are further :class:`ZenohSettings` fields (``security``...)."""
    if not timeout_s > 0:
        raise ValueError(f"connect timeout must be > 0 s, got {timeout_s!r}")
    extra = {**fields.pop("extra", {}), CONNECT_TIMEOUT_MS: int(round(timeout_s * 1000)),
             CONNECT_EXIT_ON_FAILURE: True}  # fmt: skip
    return ZenohSettings(mode="client", connect=list(endpoints), extra=extra, **fields)


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """Translate settings into a ``zenoh.Config``: explicit endpoints, no multicast scouting."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(settings.shared_memory))
    if settings.mode == "client":
        # a client whose router is not up yet keeps trying instead of failing at once
        # (bounded_client's entries in `extra`, applied below, bound it)
        conf.insert_json5(CONNECT_TIMEOUT_MS, json.dumps(-1))
        conf.insert_json5(CONNECT_EXIT_ON_FAILURE, json.dumps(False))
    for path, value in settings.extra.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session (close it in ``finally`` or use ``with``: a process ending with declared
    callback subscribers still open hangs at exit).

    A client with a bounded connect (``connect/timeout_ms`` >= 0 in ``extra``, :func:`bounded_client`)
    that reaches none of its endpoints raises :class:`NoRouterError`; any other failure
    :class:`TransportError`.
    """
    try:
        return zenoh.open(zenoh_config(settings))
    except Exception as exc:  # zenoh raises ZError with the reason in its text
        timeout_ms = settings.extra.get(CONNECT_TIMEOUT_MS)
        bounded = settings.mode == "client" and isinstance(timeout_ms, int) and timeout_ms >= 0
        # zenoh 1.10's orchestrator: "Unable to connect to any of [...]" (with "Timeout!" once timed out)
        if bounded and "Unable to connect" in str(exc):
            raise NoRouterError(settings.connect, timeout_ms / 1000, str(exc)) from None
        raise TransportError(
            f"cannot open Zenoh session ({settings.mode}, listen={settings.listen}, "
            f"connect={settings.connect}): {exc}"
        ) from exc
