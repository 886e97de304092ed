"""``flsight monitor --foxglove [PORT]`` (issue 20 item 2): the flag's forms, and the setting it sets."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.cli import build_parser
from services.topside.monitor import MonitorSettings, live_sink


@pytest.mark.parametrize(
    "argv, port",
    [([], None), (["--foxglove"], 8766), (["--foxglove", "9000"], 9000), (["--foxglove", "0"], 0)],
)
def test_the_foxglove_flag_takes_an_optional_port(argv, port):
    assert build_parser().parse_args(["monitor", *argv]).foxglove == port


def test_the_setting_is_off_by_default_and_range_checked():
    assert MonitorSettings().foxglove_port is None and live_sink(MonitorSettings()) is None
    with pytest.raises(ValidationError, match="foxglove_port"):
        MonitorSettings(foxglove_port=70000)
