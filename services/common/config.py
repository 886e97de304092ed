"""Settings of every service, declared once as pydantic models and loaded in layers.

Layers, later wins: the deploy YAML (``services.<name>.settings`` plus the shared ``vehicle_id`` and
``zenoh`` blocks), then command-line flags (``--connect``, ``--listen``, ``--mode``), then
``--cfg KEY:VALUE`` overrides (``KEY`` a dotted path into the settings, ``VALUE`` read as YAML).
A bad configuration fails at start with a :class:`~schemas.errors.ConfigError` naming the file, the
field and the value.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from schemas.errors import ConfigError
from schemas.keys import ROOT, SCHEMA_OF, check_id

from .dive import check_dive_id, dive_id_from_env
from .security import SecurityError, SecuritySettings, security_entries, tls_listen_endpoints

__all__ = [
    "check_seq_base",
    "ZenohSettings",
    "ServiceSettings",
    "load_settings",
    "add_common_flags",
    "read_yaml",
    "apply_override",
    "format_validation_error",
]

S = TypeVar("S", bound="ServiceSettings")


class TopsideLinkSettings(BaseModel):
    """How a vehicle's router treats its links to topside (a router setting; see deploy/vehicle.yaml).

    ``never_block``: nothing the router sends over these links may make it wait on them (a radio out of
    range, a slow acoustic modem, a cable cut without a FIN), so topside loses messages rather than
    holding up the vehicle; it catches up from the trigger store and the map grid. Two Zenoh
    ``qos/network`` overwrites to congestion control *drop*:

    - on *egress*, the samples and queries the router sends to topside;
    - on *ingress*, the queries topside sends. This is what covers the replies: ``qos/network`` has no
      overwrite for replies, and the router sends a reply, and the final response, back with the QoS of
      the query as it arrived (zenoh ``route_send_response``: ``msg.ext_qos = query.src_qos``), not the
      QoS the queryable replied with. A query is a *block* message by default, so without this rule a
      reply to topside behind a congested link waited in the router for a free batch, up to
      ``transport/link/tx/queue/congestion_control/block/wait_before_close`` (5 s), holding the lock of
      that link's *data* priority queue; the router's receive task for navigation, passing each
      ``nav/state`` sample to topside too, waited on that lock, and navigation stopped reaching the
      vehicle's own subscribers for 5-9 s (``tests/integration/test_link_cut.py``, the slow link, with
      the monitor's ``map_max_rtt_ms`` gate off; with this rule, about 0.2 s: the navigation period).

    What is left blocking towards topside is Zenoh's own declarations and liveliness answers, at
    *control* priority, never sharing a queue with samples. ``sonar_frame_hz``: at most this many sonar
    frames per second go to each topside link (Zenoh ``downsampling`` on egress); ``None`` sends every
    frame. ``downsample_hz``: the same for other topics (``nav/state: 5``).
    """

    model_config = ConfigDict(extra="forbid")

    link_protocols: list[Literal["tls", "tcp", "quic", "udp", "ws"]] = Field(
        ["tls"], min_length=1, description="Links that are topside links (the services use tcp on loopback)."
    )
    never_block: bool = Field(True, description="Drop rather than block on these links.")
    sonar_frame_hz: float | None = Field(2.0, gt=0, description="Sonar frames per second to topside.")
    downsample_hz: dict[str, float] = Field(default_factory=dict, description="Other topics: Hz to topside.")

    @field_validator("downsample_hz")
    @classmethod
    def _topics(cls, v: dict[str, float]) -> dict[str, float]:
        for topic, hz in v.items():
            if topic not in SCHEMA_OF:
                raise ValueError(f"unknown topic {topic!r}; known: {sorted(SCHEMA_OF)}")
            if not hz > 0:
                raise ValueError(f"{topic}: rate must be > 0 Hz, got {hz}")
        return v

    def entries(self) -> dict[str, Any]:
        """The Zenoh config entries (json5 path -> value) of this policy."""
        out: dict[str, Any] = {}
        where = {"link_protocols": list(self.link_protocols), "flows": ["egress"]}
        if self.never_block:
            out["qos/network"] = [
                {
                    "id": "topside-never-blocks",
                    "messages": ["put", "delete", "query"],
                    **where,
                    "overwrite": {"congestion_control": "drop"},
                },
                {
                    # replies go back with their query's QoS (see the class doc): topside's queries made
                    # droppable on the way in make every reply and final response to them droppable
                    "id": "topside-replies-never-block",
                    "messages": ["query"],
                    "link_protocols": list(self.link_protocols),
                    "flows": ["ingress"],
                    "overwrite": {"congestion_control": "drop"},
                },
            ]
        rates = dict(self.downsample_hz)
        if self.sonar_frame_hz is not None:
            rates["sonar/frame"] = self.sonar_frame_hz
        if rates:
            out["downsampling"] = [
                {
                    "id": "topside-downsampling",
                    "messages": ["put"],
                    **where,
                    "rules": [
                        {"key_expr": f"{ROOT}/*/{t}", "freq": float(hz)} for t, hz in sorted(rates.items())
                    ],
                }
            ]
        return out


class ZenohSettings(BaseModel):
    """How a process joins the Zenoh network. Multicast scouting is off: endpoints are explicit."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("client", description="Zenoh session mode.")
    connect: list[str] = Field(
        default_factory=list, description="Endpoints to connect to, e.g. tcp/127.0.0.1:7447."
    )
    listen: list[str] = Field(
        default_factory=list,
        description="Endpoints to listen on. Empty = none (never the all-interfaces default).",
    )
    multicast_scouting: bool = Field(
        False, description="Zenoh multicast scouting (off: explicit endpoints only)."
    )
    lease_ms: int = Field(3000, ge=100, description="Link lease: a frozen peer is declared gone after this.")
    shared_memory: bool = Field(True, description="Use Zenoh shared memory between local processes.")
    extra: dict[str, Any] = Field(
        default_factory=dict, description="Raw Zenoh config entries (json5 path -> value) for TLS, auth, ACL."
    )
    topside_link: TopsideLinkSettings | None = Field(
        None, description="Router only: how links to topside are treated (never block, downsampling)."
    )
    security: SecuritySettings | None = Field(
        None,
        description="TLS, user/password and access control (services.common.security); expanded into "
        "`extra` when validated, entries already in `extra` win.",
    )

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            proto, sep, rest = e.partition("/")
            if not sep or not rest or proto not in {"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"}:
                raise ValueError(f"endpoint {e!r} must look like tcp/127.0.0.1:7447")
        return v

    @model_validator(mode="after")
    def _security(self) -> ZenohSettings:
        # expanded here so that every session opened from these settings applies it (open_session
        # inserts `extra`); a missing certificate or password file fails at start, naming the file
        try:
            entries = security_entries(self.security)
        except SecurityError as exc:
            raise ValueError(f"security: {exc}") from None
        if self.topside_link is not None:
            entries.update(self.topside_link.entries())
        if entries:
            self.extra = {**entries, **self.extra}
        if self.security is not None:  # the TLS handshake timeout is a setting of each listen endpoint
            self.listen = tls_listen_endpoints(self.listen, self.security.tls)
        return self


class ServiceSettings(BaseModel):
    """Settings every service has. Each service subclasses this with its own documented fields."""

    model_config = ConfigDict(extra="forbid")

    vehicle_id: str = Field("auv1", description="Vehicle id: the second element of every key expression.")
    zenoh: ZenohSettings = Field(default_factory=ZenohSettings, description="Zenoh session of this service.")
    health_period_s: float = Field(1.0, gt=0, le=60, description="Period of the Health message (s).")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = Field("INFO", description="Log level.")
    dive_id: str = Field(
        default_factory=dive_id_from_env,
        description="The dive this run belongs to (services.common.dive): set by `flsight up` for every "
        "service it starts (FLSIGHT_DIVE_ID), so a restarted service carries on the same dive.",
    )

    @field_validator("vehicle_id")
    @classmethod
    def _vid(cls, v: str) -> str:
        check_id(v)
        return v

    @field_validator("dive_id")
    @classmethod
    def _dive(cls, v: str) -> str:
        return check_dive_id(v)


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping, got {type(data).__name__}")
    return data


def format_validation_error(exc: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid configuration"]
    for err in exc.errors(include_url=False):
        field = ".".join(str(p) for p in err["loc"]) or "(root)"
        value = err.get("input")
        shown = repr(value) if not isinstance(value, dict) else "{...}"
        lines.append(f"  field {field}: {err['msg']} (value {shown})")
    return "\n".join(lines)


def apply_override(tree: dict[str, Any], item: str) -> None:
    """Apply one ``KEY:VALUE`` override (dotted key, YAML value) to a nested dict in place."""
    key, sep, raw = item.partition(":")
    if not sep or not key:
        raise ConfigError(f"--cfg {item!r}: expected KEY:VALUE, e.g. health_period_s:0.5")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--cfg {item!r}: value is not valid YAML: {exc}") from None
    node = tree
    parts = key.split(".")
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"--cfg {item!r}: {p!r} is not a section")
        node = nxt
    node[parts[-1]] = value


def add_common_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--deploy", metavar="YAML", help="Deploy configuration (e.g. deploy/vehicle.yaml).")
    parser.add_argument("--vehicle-id", help="Override vehicle_id.")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode.")
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to."
    )
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on.")
    parser.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="Override one setting (dotted key, YAML value); repeatable.",
    )


def deploy_layer(deploy: dict[str, Any], service: str, source: str) -> dict[str, Any]:
    """The settings tree of one service from a deploy file: shared blocks, then its own section."""
    tree: dict[str, Any] = {}
    if "vehicle_id" in deploy:
        tree["vehicle_id"] = deploy["vehicle_id"]
    zenoh = deploy.get("zenoh", {})
    if not isinstance(zenoh, dict):
        raise ConfigError(f"{source}: field zenoh must be a mapping")
    if "services" in zenoh:
        tree["zenoh"] = dict(zenoh["services"])
    section = deploy.get("services", {}).get(service, {}) or {}
    if not isinstance(section, dict):
        raise ConfigError(f"{source}: field services.{service} must be a mapping")
    own = section.get("settings", {}) or {}
    if not isinstance(own, dict):
        raise ConfigError(f"{source}: field services.{service}.settings must be a mapping")
    for k, v in own.items():
        if k == "zenoh" and isinstance(v, dict):
            tree.setdefault("zenoh", {}).update(v)
        else:
            tree[k] = v
    return tree


def load_settings(
    cls: type[S],
    service: str,
    args: argparse.Namespace | None = None,
    deploy_path: str | Path | None = None,
    overrides: Sequence[str] = (),
) -> S:
    """Build a service's settings from the layers; raises :class:`ConfigError` naming file, field, value."""
    path = deploy_path or (args.deploy if args is not None else None)
    tree: dict[str, Any] = {}
    source = "defaults"
    if path:
        source = str(path)
        tree = deploy_layer(read_yaml(path), service, source)
    if args is not None:
        z = tree.setdefault("zenoh", {})
        if args.mode:
            z["mode"] = args.mode
        if args.connect:
            z["connect"] = list(args.connect)
        if args.listen:
            z["listen"] = list(args.listen)
        if args.vehicle_id:
            tree["vehicle_id"] = args.vehicle_id
        overrides = [*overrides, *args.cfg]
    for item in overrides:
        apply_override(tree, item)
        source = f"{source} + --cfg" if "--cfg" not in source else source
    try:
        return cls.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None


def check_seq_base(v: str | int) -> str | int:
    """A publisher's ``seq_base`` setting: 'clock' or an int >= 0 (the bridges')."""
    if v != "clock" and v < 0:
        raise ValueError(f"must be 'clock' or an int >= 0, got {v}")
    return v
