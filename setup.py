"""Build hook (the project's metadata is pyproject.toml's): a wheel carries the shipped deploy files.

``deploy/vehicle.yaml`` and ``deploy/topside.yaml`` are the one copy (docs, systemd units and tests name
them there); the build copies them into the package as ``services/deploy_data/``, where an installed
flsight finds them (services.common.deploy_files). MANIFEST.in puts them in an sdist too.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DEPLOY_FILES = ("vehicle.yaml", "topside.yaml")  # services.common.deploy_files.DEPLOY_FILES


class BuildPyWithDeploy(build_py):
    def run(self) -> None:
        super().run()
        target = Path(self.build_lib) / "services" / "deploy_data"
        self.mkpath(str(target))
        for name in DEPLOY_FILES:
            self.copy_file(str(Path("deploy") / name), str(target / name))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        target = Path(self.build_lib) / "services" / "deploy_data"
        return [*super().get_outputs(include_bytecode), *(str(target / n) for n in DEPLOY_FILES)]


setup(cmdclass={"build_py": BuildPyWithDeploy})
