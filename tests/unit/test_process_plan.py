"""``flsight process``'s plan: which files make a dive, and the per-service settings it passes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from schemas.errors import ConfigError
from services.process import FileScan, _user_cfg, plan_dives


def _scan(name: str, frames: int, nav: int = 0) -> FileScan:
    return FileScan(Path(name), "aris", Counter({"sonar/frame": frames, "nav/dvl": nav}) + Counter())


def test_each_sonar_file_is_a_dive_and_navigation_files_join_every_dive(tmp_path):
    a, b, dvl = _scan("a.aris", 10), _scan("b.aris", 5), _scan("dive.pd0", 0, nav=100)
    extra = _scan("more.pd0", 0, nav=7)
    dives = plan_dives([a, dvl, b], [extra], tmp_path, one_dive=False)
    assert [d.name for d in dives] == ["a", "b"]
    assert [d.out for d in dives] == [tmp_path / "a", tmp_path / "b"]
    assert [[f.path.name for f in d.files] for d in dives] == [
        ["a.aris", "dive.pd0", "more.pd0"],
        ["b.aris", "dive.pd0", "more.pd0"],
    ]
    one = plan_dives([a, dvl, b], [], tmp_path, one_dive=True)
    assert len(one) == 1 and one[0].out == tmp_path and one[0].frames == 15
    same = plan_dives([_scan("x/d.aris", 1), _scan("y/d.aris", 2)], [], tmp_path, one_dive=False)
    assert [d.name for d in same] == ["d-0", "d-1"]  # two files of one name keep two folders


def test_navigation_alone_is_one_dive_without_a_map():
    dives = plan_dives([_scan("dive.pd0", 0, nav=3), _scan("b.pd0", 0, nav=1)], [], Path("out"), False)
    assert len(dives) == 1 and dives[0].frames == 0 and len(dives[0].files) == 2


def test_settings_go_to_the_service_they_name():
    services = {"seafloor_mapper": None, "detection_trigger": None}
    got = _user_cfg(
        ["seafloor_mapper.sonar_tilt_deg:12", "detection_trigger.scenario.return_mode:immediate"], services
    )
    assert got == {
        "seafloor_mapper": ["--cfg", "sonar_tilt_deg:12"],
        "detection_trigger": ["--cfg", "scenario.return_mode:immediate"],
    }
    with pytest.raises(ConfigError, match="no service 'mapper'"):
        _user_cfg(["mapper.sonar_tilt_deg:12"], services)
    with pytest.raises(ConfigError, match="expected SERVICE.KEY:VALUE"):
        _user_cfg(["sonar_tilt_deg:12"], services)
