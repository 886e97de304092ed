"""The service base every flsight service uses: the imperative shell around a functional core.

A service declares its inputs with :meth:`Service.subscribe` (each with a queue chosen on purpose:
a bounded *ring* for sonar frames, which keeps the newest and counts what it sheds, or a *FIFO* for
navigation, triggers and commands, which never drops), its outputs with :meth:`Service.publisher`,
and implements handlers that take decoded, validated messages. The base does the rest:

* opens the Zenoh session (:func:`~services.common.session.open_session`) and closes it in ``finally``;
* declares a liveliness token at ``flsight/<vehicle_id>/health/<service>``;
* publishes a :class:`~schemas.health.Health` message every ``health_period_s``;
* decodes every payload in the worker thread; a bad payload is counted per reason, logged and
  dropped; a handler that raises is logged and counted; the service keeps running;
* stops cleanly on SIGINT/SIGTERM.

Zenoh's callbacks only enqueue raw bytes, so a slow handler never blocks Zenoh's own threads.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from schemas.base import Message
from schemas.codec import decode, encode, encoding_of
from schemas.errors import DecodeError, QueryRefused
from schemas.health import Health
from schemas.keys import SCHEMA_OF, Keys

from .config import ServiceSettings
from .deferred import import_deferred
from .session import open_session
from .stamps import StampGuard, StampRejected

__all__ = [
    "Service",
    "Ring",
    "Fifo",
    "TypedPublisher",
    "QueryLimits",
    "TokenBucket",
    "query_params",
    "int_param",
    "floats_param",
]

log = logging.getLogger("flsight.service")


@dataclass(frozen=True)
class Ring:
    """Bounded queue that keeps the newest ``capacity`` messages and counts what it sheds (sonar)."""

    capacity: int = 4


@dataclass(frozen=True)
class Fifo:
    """Queue that never drops (navigation, triggers, commands); ``warn_depth`` logs a growing backlog."""

    warn_depth: int = 10_000


class QueryLimits(BaseModel):
    """How many queries a queryable answers (the security issue's "a watcher can demand unbounded replies").

    Zenoh does not tell a queryable who asks: the querier's ``source_info`` is whatever the querier
    wrote (or nothing), and the identity the router checked (certificate, user) stays in the router. So
    the limit is one token bucket *per queryable*, shared by every querier: ``rate_hz`` queries a second
    on average, ``burst`` at once; a query that finds the bucket empty, or ``max_waiting`` queries
    already waiting for the worker, is answered at once with a typed refusal (``rate_limited`` /
    ``busy``, :class:`~schemas.errors.QueryRefused`) and costs the worker nothing.
    """

    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(10.0, gt=0, le=10_000, description="Queries answered per second, on average.")
    burst: int = Field(20, ge=1, le=100_000, description="Queries answered at once after a quiet spell.")
    max_waiting: int = Field(8, ge=1, le=10_000, description="Queries waiting for the worker at most.")


class TokenBucket:
    """``rate`` tokens a second, at most ``burst`` kept; :meth:`take` spends one if there is one.
    ``clock`` is injectable so that tests need no waiting."""

    def __init__(self, rate: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self.clock = float(rate), int(burst), clock
        self.tokens = float(burst)
        self.at = clock()
        self.refused = 0

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.refused += 1
        return False


def query_params(query: zenoh.Query, allowed: set[str]) -> dict[str, str]:
    """The selector's parameters as a dict; :class:`QueryRefused` (``bad_parameter``) for one not in
    ``allowed`` (its name is not echoed: a name may be anything)."""
    params = dict(query.parameters)
    unknown = set(params) - allowed
    if unknown:
        raise QueryRefused("bad_parameter", f"unknown parameter(s); this queryable takes {sorted(allowed)}")
    return params


def int_param(params: dict[str, str], name: str, lo: int, hi: int, default: int | None = None) -> int:
    """Parameter ``name`` as an integer in ``[lo, hi]`` (``default`` when absent or empty), else
    :class:`QueryRefused` (``bad_parameter``) naming the rule, not the value."""
    text = params.get(name) or ""
    if not text and default is not None:
        return default
    if not (0 < len(text) <= 20 and text.isascii() and text.lstrip("-").isdigit()):
        raise QueryRefused("bad_parameter", f"{name} must be an integer from {lo} to {hi}")
    value = int(text)
    if not lo <= value <= hi:
        raise QueryRefused("bad_parameter", f"{name} must be an integer from {lo} to {hi}")
    return value


def floats_param(params: dict[str, str], name: str, n: int, bound: float) -> list[float]:
    """Parameter ``name`` as ``n`` comma-separated finite numbers of magnitude at most ``bound``."""
    parts = (params.get(name) or "").split(",")
    try:
        if len(parts) != n or any(len(p) > 32 for p in parts):
            raise ValueError
        values = [float(p) for p in parts]
    except ValueError:
        raise QueryRefused("bad_parameter", f"{name} must be {n} comma-separated numbers") from None
    if not all(math.isfinite(v) and abs(v) <= bound for v in values):
        raise QueryRefused("bad_parameter", f"{name} must be {n} finite numbers within +-{bound:g}")
    return values


@dataclass
class _Subscription:
    topic: str
    key: str
    cls: type[Message] | None  # None: the handler takes the payload's bytes (subscribe_bytes)
    handler: Callable[[Any, str], None]
    policy: Ring | Fifo
    queue: deque = field(default_factory=deque)
    shed: int = 0
    is_query: bool = False
    bucket: TokenBucket | None = None
    max_waiting: int = 0


class TypedPublisher:
    """Publishes one schema on one key, counting what it sends."""

    def __init__(self, service: Service, key: str, cls: type[Message], publisher: zenoh.Publisher) -> None:
        self._service, self.key, self.cls, self._pub = service, key, cls, publisher
        self._encoding = zenoh.Encoding(encoding_of(cls))

    def put(self, message: Message, *, seq: int | None = None) -> None:
        """Publish ``message``; ``seq`` (>= 0), when given, goes into the payload's header in place of
        the message's own (:func:`schemas.codec.encode`)."""
        if type(message) is not self.cls:
            raise TypeError(f"{self.key} carries {self.cls.__name__}, not {type(message).__name__}")
        self._pub.put(encode(message, seq=seq), encoding=self._encoding)
        self._service.messages_out[self.key] += 1


class Service:
    """Base class of a service process. Subclasses set ``name`` and implement :meth:`setup`."""

    name: ClassVar[str] = "service"

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.keys = Keys(settings.vehicle_id)
        self.log = logging.getLogger(f"flsight.{self.name}")
        self.session: zenoh.Session | None = None
        self.stop_event = threading.Event()
        self.started_at = time.monotonic()
        self.restarts = int(os.environ.get("FLSIGHT_RESTARTS", "0") or 0)
        # where this process's own sequence numbers start: µs since the epoch at start, so a restarted
        # process never repeats one its previous run sent (while it sends under 10^6 a second per key);
        # stays below 2^53 (exact in JavaScript) until the year 2255
        self.seq_base = time.time_ns() // 1000
        self.messages_in: Counter[str] = Counter()
        self.messages_out: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.handler_errors = 0
        self.last_error: str | None = None
        self.last_input_stamp_ns: dict[str, int] = {}
        self.last_input_seq: dict[str, int] = {}
        self._subs: list[_Subscription] = []
        self._zenoh_entities: list[Any] = []
        self._cond = threading.Condition()
        self._arrival = 0
        self._health_pub: TypedPublisher | None = None
        self._health_seq = 0
        self._tick_period: float | None = None
        self.stamps = StampGuard()  # the stamp policy of every input stream the service checks
        self.conditions: dict[str, str] = {}  # what degrades the service now (set_degraded), and why

    # ---------------------------------------------------------------- declared by subclasses

    def setup(self) -> None:
        """Declare subscriptions and publishers. Called once the session is open."""

    def on_tick(self) -> None:
        """Called every ``tick_period_s`` (see :meth:`set_tick`) from the worker thread."""

    def teardown(self) -> None:
        """Called before the session closes (flush stores here)."""

    def progress(self) -> dict[str, Any]:
        """Extra counters for the health message (``rejected`` reasons from the core, ...)."""
        return {}

    # ---------------------------------------------------------------- helpers for subclasses

    def set_tick(self, period_s: float) -> None:
        self._tick_period = period_s

    def subscribe(
        self,
        topic: str,
        handler: Callable[[Any, str], None],
        policy: Ring | Fifo,
        vehicle_id: str | None = None,
    ) -> None:
        """Subscribe to a data topic (``'sonar/frame'``); ``handler(message, key)`` runs in the worker."""
        keys = Keys(vehicle_id) if vehicle_id else self.keys
        self.subscribe_key(keys.topic(topic), SCHEMA_OF[topic], handler, policy)

    def subscribe_key(
        self, key: str, cls: type[Message], handler: Callable[[Any, str], None], policy: Ring | Fifo
    ) -> None:
        """Subscribe to any key expression (wildcards allowed) that carries ``cls``."""
        self._subscribe(key, cls, handler, policy)

    def subscribe_bytes(self, key: str, handler: Callable[[bytes, str], None], policy: Ring | Fifo) -> None:
        """Subscribe to a key expression whose payloads are not flsight messages (a foreign encoding,
        ROS 2's CDR): ``handler(payload_bytes, key)`` runs in the worker, in arrival order with the rest,
        and does its own decoding (and counting, :meth:`note_error`, of what does not decode)."""
        self._subscribe(key, None, handler, policy)

    def _subscribe(
        self, key: str, cls: type[Message] | None, handler: Callable[[Any, str], None], policy: Ring | Fifo
    ) -> None:
        assert self.session is not None, "subscribe() from setup()"
        sub = _Subscription(key, key, cls, handler, policy)
        self._subs.append(sub)

        def on_sample(sample: zenoh.Sample, sub: _Subscription = sub) -> None:
            item = (str(sample.key_expr), sample.payload.to_bytes())
            with self._cond:
                self._arrival += 1
                q = sub.queue
                if isinstance(sub.policy, Ring) and len(q) >= sub.policy.capacity:
                    q.popleft()
                    sub.shed += 1
                q.append((self._arrival, item))
                if isinstance(sub.policy, Fifo) and len(q) == sub.policy.warn_depth:
                    log.warning("%s: %d messages waiting; the consumer is falling behind", sub.key, len(q))
                self._cond.notify()

        self._zenoh_entities.append(self.session.declare_subscriber(sub.key, on_sample))

    def queryable(
        self,
        key: str,
        handler: Callable[[zenoh.Query], list[Message]],
        limits: QueryLimits | None = None,
    ) -> None:
        """Answer queries on ``key`` in the worker thread: ``handler(query)`` returns the reply messages.

        At most ``limits`` (:class:`QueryLimits`, its defaults if None) are answered; the others get a
        ``rate_limited`` or ``busy`` refusal from Zenoh's thread at once. A handler that raises
        :class:`~schemas.errors.QueryRefused` answers with that refusal; any other exception with an
        ``internal`` refusal that carries nothing of the exception (logged here, counted)."""
        assert self.session is not None, "queryable() from setup()"
        limits = limits or QueryLimits()
        sub = _Subscription(key, key, Message, handler, Fifo(), is_query=True)
        sub.bucket = TokenBucket(limits.rate_hz, limits.burst)
        sub.max_waiting = limits.max_waiting
        self._subs.append(sub)

        def on_query(query: zenoh.Query, sub: _Subscription = sub) -> None:
            with self._cond:
                refusal = None
                if len(sub.queue) >= sub.max_waiting:
                    refusal = QueryRefused("busy", f"{sub.max_waiting} queries are waiting; ask again later")
                elif sub.bucket is not None and not sub.bucket.take():
                    refusal = QueryRefused(
                        "rate_limited", f"more than {sub.bucket.rate:g} queries a second; ask again later"
                    )
                if refusal is None:
                    self._arrival += 1
                    sub.queue.append((self._arrival, query))
                    self._cond.notify()
                    return
                self.rejected[f"query_{refusal.reason}"] += 1
            try:  # answered here, in Zenoh's thread: a refused query never reaches the worker
                query.reply_err(refusal.payload(), encoding=zenoh.Encoding.APPLICATION_JSON)
            finally:
                query.drop()

        self._zenoh_entities.append(self.session.declare_queryable(key, on_query))

    def publisher(self, topic: str, reliable: bool = True) -> TypedPublisher:
        """A publisher for a data topic. ``reliable=False`` drops under congestion (sonar frames)."""
        assert self.session is not None, "publisher() from setup()"
        key = self.keys.topic(topic)
        pub = self.session.declare_publisher(
            key,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
        )
        self._zenoh_entities.append(pub)
        return TypedPublisher(self, key, SCHEMA_OF[topic], pub)

    def admit_stamp(self, stream: str, stamp_ns: int) -> bool | None:
        """Judge an input's stamp by the service's stamp policy (:mod:`services.common.stamps`): None when
        it is rejected (counted, logged; the input must produce nothing), else whether the stream was
        just resynchronised to a new clock (the caller drops what it kept of that stream's past)."""
        try:
            resynced = self.stamps.admit(stream, stamp_ns)
        except StampRejected as exc:
            self.note_error(exc.reason, str(exc))
            return None
        if resynced:
            self.log.warning("%s: resynchronised to a new clock at stamp %d", stream, stamp_ns)
        return resynced

    def set_degraded(self, condition: str, reason: str | None) -> None:
        """Mark the service degraded by ``condition`` (a store that cannot be written, ...) with
        ``reason``, or clear it with None; health says ``degraded`` while any condition holds."""
        if reason is None:
            if self.conditions.pop(condition, None) is not None:
                self.log.info("%s: recovered", condition)
        else:
            if condition not in self.conditions:
                self.log.error("degraded (%s): %s", condition, reason)
            self.conditions[condition] = reason
            self.last_error = f"{condition}: {reason}"

    def note_error(self, reason: str, text: str) -> None:
        """Count and log a rejection the core found (bad navigation, bad frame geometry...)."""
        self.rejected[reason] += 1
        self.last_error = text
        if self.rejected[reason] <= 5 or self.rejected[reason] % 100 == 0:
            self.log.warning("rejected (%s, #%d): %s", reason, self.rejected[reason], text)

    # ---------------------------------------------------------------- health

    def health(self) -> Health:
        extra = self.progress()
        rejected = dict(self.rejected)
        for k, v in extra.get("rejected", {}).items():
            rejected[k] = rejected.get(k, 0) + v
        with self._cond:
            depths = {s.key: len(s.queue) for s in self._subs}
            shed = {s.key: s.shed for s in self._subs if isinstance(s.policy, Ring)}
        msg = Health.build(
            time.time_ns(),
            self._health_seq,
            f"{self.name}",
            service=self.name,
            pid=os.getpid(),
            uptime_s=time.monotonic() - self.started_at,
            restarts=self.restarts,
            messages_in=dict(self.messages_in),
            messages_out=dict(self.messages_out),
            rejected=rejected,
            rejected_total=sum(rejected.values()),
            handler_errors=self.handler_errors,
            shed=shed,
            queue_depths=depths,
            last_error=self.last_error,
            last_input_stamp_ns=dict(self.last_input_stamp_ns),
            last_input_seq=dict(self.last_input_seq),
            state=self._state(),
        )
        self._health_seq += 1
        return msg

    def _state(self) -> str:
        if self.stop_event.is_set():
            return "stopping"
        return "degraded" if self.stamps.degraded or self.conditions else "running"

    def publish_health(self) -> None:
        if self.session is None:
            return
        if self._health_pub is None:
            key = self.keys.status(self.name)
            pub = self.session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE)
            self._zenoh_entities.append(pub)
            self._health_pub = TypedPublisher(self, key, Health, pub)
        self._health_pub.put(self.health())

    # ---------------------------------------------------------------- the loop

    def _next_item(self, timeout: float) -> tuple[_Subscription, tuple[str, bytes]] | None:
        with self._cond:
            best = None
            for s in self._subs:
                if s.queue and (best is None or s.queue[0][0] < best.queue[0][0]):
                    best = s
            if best is None:
                self._cond.wait(timeout)
                return None
            return best, best.queue.popleft()[1]

    def _answer(self, sub: _Subscription, query: zenoh.Query) -> None:
        self.messages_in[sub.key] += 1
        try:
            replies = sub.handler(query)
            for msg in replies:
                query.reply(sub.key, encode(msg), encoding=zenoh.Encoding(encoding_of(type(msg))))
                self.messages_out[sub.key] += 1
        except QueryRefused as exc:  # a typed refusal: the querier is told what was wrong, nothing else
            self.rejected[f"query_{exc.reason}"] += 1
            query.reply_err(exc.payload(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # a bad query (or handler) must never stop the service
            self.handler_errors += 1
            self.last_error = f"query on {sub.key}: {type(exc).__name__}: {exc!r}"
            self.log.warning("query on %s (%r) failed: %r", sub.key, str(query.selector), exc)
            refusal = QueryRefused("internal", "the service could not answer this query (it logged why)")
            query.reply_err(refusal.payload(), encoding=zenoh.Encoding.APPLICATION_JSON)
        finally:
            query.drop()  # the querier's get() completes now, not whenever this object is collected

    def _dispatch(self, sub: _Subscription, item: Any) -> None:
        if sub.is_query:
            self._answer(sub, item)
            return
        key, payload = item
        self.messages_in[key] += 1
        if sub.cls is None:  # subscribe_bytes: the handler decodes
            self._handle(sub, payload, key)
            return
        try:
            msg = decode(payload, sub.cls, key)
        except DecodeError as exc:
            self.note_error(exc.reason, str(exc))
            return
        self._handle(sub, msg, key)
        self.last_input_stamp_ns[key] = msg.header.stamp_ns
        self.last_input_seq[key] = msg.header.seq

    def _handle(self, sub: _Subscription, msg: Any, key: str) -> None:
        try:
            sub.handler(msg, key)
        except Exception as exc:  # a bad handler must never stop the service
            self.handler_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.log.exception("handler for %s raised", key)

    def request_stop(self, *_: Any) -> None:
        self.stop_event.set()
        with self._cond:
            self._cond.notify_all()

    def run(self) -> int:
        """Open the session, set up, loop until stopped; always closes the session. Returns an exit code."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self.request_stop)
            signal.signal(signal.SIGINT, self.request_stop)
        import_deferred()  # what the service's modules left to its start (services.common.deferred)
        self.session = open_session(self.settings.zenoh)
        try:
            self.setup()
            # the token is the readiness signal: declared once every subscription is in place
            token = self.session.liveliness().declare_token(self.keys.liveliness(self.name))
            self._zenoh_entities.append(token)
            self.log.info("%s up (vehicle %s, pid %d)", self.name, self.settings.vehicle_id, os.getpid())
            period = self.settings.health_period_s
            next_health = time.monotonic()
            next_tick = time.monotonic() + (self._tick_period or 0.0)
            while not self.stop_event.is_set():
                now = time.monotonic()
                if now >= next_health:
                    self.publish_health()
                    next_health = now + period
                if self._tick_period is not None and now >= next_tick:
                    self._guarded(self.on_tick)
                    next_tick = now + self._tick_period
                wait = next_health - now
                if self._tick_period is not None:
                    wait = min(wait, next_tick - now)
                got = self._next_item(max(0.0, min(wait, 0.2)))
                if got is not None:
                    self._dispatch(*got)
            self._guarded(self.teardown)
            self.publish_health()
            return 0
        finally:
            for ent in reversed(self._zenoh_entities):
                try:
                    ent.undeclare()
                except Exception:  # already gone with the session
                    pass
            self.session.close()
            self.session = None
            self.log.info("%s stopped", self.name)

    def _guarded(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:
            self.handler_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.log.exception("%s raised", getattr(fn, "__name__", fn))
