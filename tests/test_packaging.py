"""The wheel: built from a copy of the tree, it holds every module and model file, no tests, and its commands run.

What must be in it is computed from the tree, not listed: every `.py` file of a package folder (a
folder with `__init__.py`, all the way up from the root, which is the `lcdp` package), every file
under models/ and every YAML config under policy/ and eval/. tests/ and examples/ must not be in it.
The wheel is then installed non-editable into a temporary target and its console script is run
from outside the repository, so nothing can come from the checkout.
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOT_SHIPPED = {"tests", "examples", "build", "dist"}
DATA_CONFIG_DIRS = ("policy", "eval")  # YAML configs anywhere below these ship too
_NEVER_COPIED = shutil.ignore_patterns(".git", "*.egg-info", "__pycache__", "*.pyc", "*.zarr", ".pytest_cache")
_ROOT_OUTPUTS = {"build", "dist", "data", "runs", ".whl", ".gl", ".benchmarks"}  # outputs of commands run in the root


def copy_ignore(folder: str, names: list[str]) -> set[str]:
    ignored = _NEVER_COPIED(folder, names)
    return ignored | (_ROOT_OUTPUTS & set(names)) if Path(folder) == ROOT else ignored


def package_folders(root: Path):
    """The root and every folder below it that is a package (has __init__.py, as do its parents)."""
    yield root
    stack = [p for p in root.iterdir() if p.is_dir() and p.name not in NOT_SHIPPED and not p.name.startswith(".")]
    while stack:
        folder = stack.pop()
        if (folder / "__init__.py").is_file():
            yield folder
            stack += [p for p in folder.iterdir() if p.is_dir() and p.name != "__pycache__"]


def expected_files(root: Path) -> set[str]:
    files = set()
    for folder in package_folders(root):
        files |= {f"lcdp/{p.relative_to(root).as_posix()}" for p in folder.glob("*.py")}
    files.discard("lcdp/setup.py")  # the build script, not a module
    files |= {f"lcdp/{p.relative_to(root).as_posix()}" for p in (root / "models").rglob("*")
              if p.is_file() and p.suffix not in (".py", ".pyc")}
    for folder in DATA_CONFIG_DIRS:
        files |= {f"lcdp/{p.relative_to(root).as_posix()}" for p in (root / folder).rglob("*.yaml")}
    return files


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy, so the build writes no build/ or egg-info into the checkout
    shutil.copytree(ROOT, src, ignore=copy_ignore)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(tmp / "dist"), str(src)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (built,) = (tmp / "dist").glob("lcdp-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    target = tmp_path_factory.mktemp("target")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                           str(wheel)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return target


def wheel_names(wheel: Path) -> set[str]:
    with zipfile.ZipFile(wheel) as z:
        return set(z.namelist())


def test_the_wheel_holds_every_module_model_file_and_config_of_the_tree(wheel):
    names = wheel_names(wheel)
    expected = expected_files(ROOT)
    assert "lcdp/eval/hardware/__init__.py" in expected and "lcdp/models/package.xml" in expected  # sanity
    missing = sorted(expected - names)
    assert not missing, f"missing from the wheel: {missing}"


def test_the_wheel_ships_no_tests_examples_or_build_script(wheel):
    names = wheel_names(wheel)
    outside = sorted(n for n in names if not n.startswith(("lcdp/", "lcdp-")))
    assert not outside, f"files outside the lcdp package: {outside}"
    for folder in ("tests", "examples"):
        assert not [n for n in names if n.startswith(f"lcdp/{folder}/")], f"{folder}/ is in the wheel"
    assert "lcdp/setup.py" not in names
    assert not [n for n in names if "__pycache__" in n]


@pytest.mark.parametrize("command, usage", [
    (["deploy", "--help"], "lcdp deploy"),
    (["sim-robot", "--help"], "lcdp sim-robot"),
    (["eval", "merge", "--help"], "lcdp eval merge"),  # a real subcommand, with its own usage
])
def test_commands_run_from_a_non_editable_install(installed, tmp_path, command, usage):
    env = dict(os.environ, PYTHONPATH=str(installed))
    where = subprocess.run([sys.executable, "-c", "import lcdp; print(lcdp.__file__)"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=60)
    assert Path(where.stdout.strip()).is_relative_to(installed), where.stdout + where.stderr
    proc = subprocess.run([str(installed / "bin" / "lcdp"), *command], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith(f"usage: {usage}"), proc.stdout
