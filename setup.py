"""Package discovery for lcdp; everything else (metadata, package data) is in pyproject.toml.

The repository root *is* the `lcdp` package (pyproject's package-dir {"lcdp" = "."}): envs/ is
lcdp.envs, eval/hardware/ is lcdp.eval.hardware, and so on. setuptools' own discovery (and
`[tool.setuptools.packages.find]`) would name those folders `envs`, `eval.hardware`, ... as top-level
packages and cannot add a prefix, so this file finds every package folder under the root and names
it `lcdp.<dotted path>`: a new subpackage ships without editing a list. Not shipped: tests/ (the
test suite and its harnesses), examples/ (separate plugin packages with their own pyproject), build
outputs, and this file itself (it sits in the root package's folder, so it would be `lcdp.setup`).
"""

from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
NOT_SHIPPED = ("tests", "examples", "build", "dist")


class BuildPy(build_py):
    """build_py that leaves this setup script out of the root package."""

    def find_package_modules(self, package, package_dir):
        modules = super().find_package_modules(package, package_dir)
        return [m for m in modules if not (package == "lcdp" and m[1] == "setup")]


subpackages = find_packages(where=str(ROOT), exclude=[p for d in NOT_SHIPPED for p in (d, f"{d}.*")])
setup(packages=["lcdp", *(f"lcdp.{name}" for name in subpackages)], cmdclass={"build_py": BuildPy})
