"""Where the shipped deploy files (``vehicle.yaml``, ``topside.yaml``) are, installed or in a checkout.

One copy is kept, ``deploy/`` at the repository's root, which the docs, the systemd units and the tests
name. A wheel carries them as package data, ``services/deploy_data/`` (the build copies them there:
``setup.py``'s ``build_py``), so that ``flsight demo`` and ``flsight process`` find their default deploy
file after a plain ``pip install``; a checkout (an editable install included) has no such folder and
uses ``deploy/`` itself.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["DEPLOY_FILES", "deploy_file"]

DEPLOY_FILES = ("vehicle.yaml", "topside.yaml")
PACKAGE_DIR = "deploy_data"  # inside the `services` package of an installed wheel
CHECKOUT_DIR = Path(__file__).resolve().parents[2] / "deploy"


def deploy_file(name: str) -> Path:
    """The path of shipped deploy file ``name`` (one of :data:`DEPLOY_FILES`): the installed package's
    copy if there is one, else the checkout's ``deploy/NAME``. Raises FileNotFoundError naming both."""
    if name not in DEPLOY_FILES:
        raise ValueError(f"{name!r} is not a shipped deploy file ({', '.join(DEPLOY_FILES)})")
    packaged = resources.files("services").joinpath(PACKAGE_DIR, name)
    if packaged.is_file():
        return Path(str(packaged))  # a wheel installs files: a real path
    checkout = CHECKOUT_DIR / name
    if checkout.is_file():
        return checkout
    raise FileNotFoundError(f"no shipped {name}: neither {packaged} nor {checkout} exists")
