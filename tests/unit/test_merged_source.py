"""Files of one dive merged by stamp (services/sensor_bridge/sources.py MergedSource)."""

from __future__ import annotations

from types import SimpleNamespace

from services.sensor_bridge.sources import FileSource, MergedSource, open_source
from tests.real_data import real_file


def _files():
    return (
        real_file("soundmetrics-aris-file-sdk", "sample.aris"),
        real_file("adcpreader-pathfinder-dvl", "PF230519.PD0"),
    )


def test_two_files_merge_in_stamp_order_and_keep_each_files_order():
    aris, pd0 = _files()
    alone = {p: [(t, m.header.stamp_ns) for t, m in FileSource(str(p)).messages()] for p in (aris, pd0)}
    merged = list(MergedSource([FileSource(str(aris)), FileSource(str(pd0))]).messages())
    stamps = [m.header.stamp_ns for _, m in merged]
    assert stamps == sorted(stamps)
    assert len(merged) == sum(len(v) for v in alone.values())
    for p, items in alone.items():  # each file's own messages, in its own order, none lost
        name = p.name
        mine = [(t, m.header.stamp_ns) for t, m in merged if m.header.source.endswith(name)]
        assert mine == items
    assert {"sonar/frame", "nav/dvl"} <= {t for t, _ in merged}


def test_open_source_merges_more_files_beside_file():
    aris, pd0 = _files()
    settings = SimpleNamespace(source="file", file=str(aris), more_files=[str(pd0)], replay_topics="sensors")
    src = open_source(settings)
    assert isinstance(src, MergedSource) and len(src.sources) == 2
    single = open_source(
        SimpleNamespace(source="file", file=str(aris), more_files=[], replay_topics="sensors")
    )
    assert isinstance(single, FileSource)
