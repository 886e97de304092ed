"""``flsight monitor --foxglove [PORT]`` (issue 20 item 2): the flag's forms."""

from __future__ import annotations

import pytest

from services.cli import build_parser


@pytest.mark.parametrize(
    "argv, port",
    [([], None), (["--foxglove"], 8766), (["--foxglove", "9000"], 9000), (["--foxglove", "0"], 0)],
)
def test_the_foxglove_flag_takes_an_optional_port(argv, port):
    assert build_parser().parse_args(["monitor", *argv]).foxglove == port
