"""Build hook: ship the demo dataset (datasets/paper17) inside the wheel.

Everything else about the package is declared in pyproject.toml. ``grasplib demo`` must work from an
installed wheel, outside a checkout, so the build copies paper17's manifest, queries, captures and meshes
(1.5 MB) into ``grasplib/data/demo/paper17``; the repository keeps one copy, in ``datasets/``.
"""
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DEMO_SOURCE = Path("datasets") / "paper17"
DEMO_FILES = ("manifest.toml", "queries.toml", "captures/*.json", "meshes/*.obj")


class BuildPyWithDemo(build_py):
    def run(self):
        super().run()
        if not DEMO_SOURCE.is_dir():  # building from an sdist made without it: the demo will say where it looked
            return
        target = Path(self.build_lib) / "grasplib" / "data" / "demo" / "paper17"
        for pattern in DEMO_FILES:
            for src in sorted(DEMO_SOURCE.glob(pattern)):
                dst = target / src.relative_to(DEMO_SOURCE)
                self.mkpath(str(dst.parent))
                self.copy_file(str(src), str(dst))


setup(cmdclass={"build_py": BuildPyWithDemo})
