"""The shipped deploy files travel in the wheel: built from a copy of the sources, installed into a
folder of its own, ``flsight demo``'s default deploy file resolves there, not to a checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from services.common.deploy_files import DEPLOY_FILES, deploy_file

REPO = Path(__file__).resolve().parents[2]


def test_a_checkout_resolves_its_own_deploy_folder():
    for name in DEPLOY_FILES:
        assert deploy_file(name) == REPO / "deploy" / name
    with pytest.raises(ValueError):
        deploy_file("../pyproject.toml")


def _source_copy(dst: Path) -> Path:
    """What an sdist holds (MANIFEST.in, the packages, the build files): the build never writes into
    the shared working tree, and nothing outside these paths can leak into the wheel."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md"):
        shutil.copy2(REPO / name, dst / name)
    for pkg in ("schemas", "services"):
        shutil.copytree(REPO / pkg, dst / pkg, ignore=ignore)
    (dst / "deploy").mkdir()
    for name in DEPLOY_FILES:
        shutil.copy2(REPO / "deploy" / name, dst / "deploy" / name)
    return dst


@pytest.mark.slow
def test_the_wheel_carries_the_deploy_files_and_an_install_finds_them(tmp_path):
    (tmp_path / "src").mkdir()
    src = _source_copy(tmp_path / "src")
    wheels = tmp_path / "wheel"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = subprocess.run(
        [*pip, "wheel", "--no-deps", "-w", str(wheels), str(src)], capture_output=True, text=True
    )
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = wheels.glob("flsight-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for name in DEPLOY_FILES:
            member = f"services/deploy_data/{name}"
            assert member in names, sorted(n for n in names if "deploy" in n)
            assert z.read(member) == (REPO / "deploy" / name).read_bytes()  # the one copy, as is
        assert not any(n.startswith("deploy/") for n in names)  # no top-level folder in site-packages

    target = tmp_path / "site"
    install = subprocess.run(
        [*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
    )
    assert install.returncode == 0, install.stdout + install.stderr
    probe = (
        "import json, services, services.demo as d, services.common.deploy_files as f\n"
        "print(json.dumps({'pkg': services.__file__, 'default': str(d.DEFAULT_DEPLOY),"
        " 'files': [str(f.deploy_file(n)) for n in f.DEPLOY_FILES]}))"
    )
    env = dict(os.environ, PYTHONPATH=str(target))  # the installed copy first, ahead of the checkout's
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, env=env, check=True
    )
    got = json.loads(out.stdout)
    assert Path(got["pkg"]).is_relative_to(target), got
    assert Path(got["default"]) == target / "services" / "deploy_data" / "vehicle.yaml"
    assert [Path(p) for p in got["files"]] == [target / "services" / "deploy_data" / n for n in DEPLOY_FILES]
    assert Path(got["default"]).read_bytes() == (REPO / "deploy" / "vehicle.yaml").read_bytes()
