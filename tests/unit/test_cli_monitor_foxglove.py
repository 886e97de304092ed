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


def test_a_busy_foxglove_port_is_a_config_error_that_names_the_flag():
    import socket

    from schemas.errors import ConfigError
    from services.interop.foxglove_live import FoxgloveLive

    with socket.socket() as s:  # another program holds the port
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        named = rf"--foxglove {port}: cannot serve Foxglove on 127.0.0.1:{port}"
        with pytest.raises(ConfigError, match=named):
            FoxgloveLive(port)
