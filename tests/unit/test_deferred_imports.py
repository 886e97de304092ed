"""The launcher's settings check does not import what the services load only at their start
(services.common.deferred), and a service process does load it before its setup."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HEAVY = ("filterpy", "scipy.stats", "scipy.optimize")


def _fresh(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_settings_check_imports_no_heavy_library():
    got = _fresh(
        "import json, sys\n"
        "from services.common.launcher import SETTINGS_OF, settings_class\n"
        "for name in SETTINGS_OF: settings_class(name)\n"
        f"print(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}}))\n"
    )
    assert got == {m: False for m in HEAVY}, got


def test_a_service_start_imports_what_its_modules_deferred():
    got = _fresh(
        "import json, sys\n"
        "from services.common.launcher import SETTINGS_OF, settings_class\n"
        "for name in SETTINGS_OF: settings_class(name)\n"
        "from services.common.deferred import import_deferred\n"
        "names = import_deferred()\n"
        f"print(json.dumps({{'names': names, 'loaded': {{m: m in sys.modules for m in {HEAVY!r}}}}}))\n"
    )
    assert {"filterpy.kalman", "scipy.optimize"} <= set(got["names"]), got
    assert got["loaded"] == {m: True for m in HEAVY}, got
