"""What one ``flsight mcap convert`` did: messages in and out per topic, what was skipped and why, time.

Shared by every profile (services/interop/foxglove.py, services/interop/ros2.py).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["ConvertReport"]


@dataclass
class ConvertReport:
    """Counts of one conversion. ``messages_in``: input messages per input topic (the flsight key);
    ``messages_out``: output messages per output topic; ``skipped``: input messages that gave no output,
    per reason; ``seconds``: wall time of the conversion; ``stamps``: per input topic, the first and
    last publish time (the messages' ``stamp_ns``, the time of measurement). The real time a recording
    covers is the longest such span of one topic (:attr:`span_s`): a recording mixes clocks (a
    simulator's pings are stamped on the mission's clock, health and map summaries on the wall clock),
    so first-to-last over every topic would be meaningless."""

    profile: str
    input: str = ""
    output: str = ""
    messages_in: dict[str, int] = field(default_factory=dict)
    messages_out: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    stamps: dict[str, list[int]] = field(default_factory=dict)

    # ---- counting (called by the profiles) ----------------------------------------------------

    def count_in(self, topic: str, stamp_ns: int | None = None) -> None:
        self.messages_in[topic] = self.messages_in.get(topic, 0) + 1
        if stamp_ns is not None and stamp_ns > 0:
            span = self.stamps.get(topic)
            if span is None:
                self.stamps[topic] = [stamp_ns, stamp_ns]
            elif stamp_ns < span[0]:
                span[0] = stamp_ns
            elif stamp_ns > span[1]:
                span[1] = stamp_ns

    def count_out(self, topic: str, n: int = 1) -> None:
        self.messages_out[topic] = self.messages_out.get(topic, 0) + n

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    # ---- totals ------------------------------------------------------------------------------

    @property
    def total_in(self) -> int:
        return sum(self.messages_in.values())

    @property
    def total_out(self) -> int:
        return sum(self.messages_out.values())

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    @property
    def span_s(self) -> float:
        """Seconds of mission the input covers: the longest first-to-last stamp span of one input topic
        (0 if no stamps were counted)."""
        return max(((b - a) / 1e9 for a, b in self.stamps.values()), default=0.0)

    @property
    def realtime_factor(self) -> float | None:
        """Mission seconds converted per wall second (None when either is zero)."""
        return self.span_s / self.seconds if self.seconds > 0 and self.span_s > 0 else None

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(
            total_in=self.total_in,
            total_out=self.total_out,
            total_skipped=self.total_skipped,
            span_s=self.span_s,
            realtime_factor=self.realtime_factor,
        )
        return d

    def format(self) -> str:
        """A human summary: one line of totals, then a line per output topic and per skip reason."""
        rt = self.realtime_factor
        speed = f", {rt:.0f}x real time" if rt is not None else ""
        lines = [
            f"{self.input} -> {self.output} ({self.profile}): {self.total_in} messages in, "
            f"{self.total_out} out, {self.total_skipped} skipped, {self.seconds:.2f} s for "
            f"{self.span_s:.1f} s of mission{speed}"
        ]
        for topic, n in sorted(self.messages_out.items()):
            lines.append(f"  out {n:7d}  {topic}")
        for reason, n in sorted(self.skipped.items()):
            lines.append(f"  skipped {n:7d}  {reason}")
        return "\n".join(lines)
