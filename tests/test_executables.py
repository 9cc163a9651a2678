"""Every console script of every ament_python package resolves the way `ros2 run` resolves it:
the package is in the ament index (resource marker), and <prefix>/lib/<package>/<executable> is an
executable file whose entry point imports. This is what makes `ros2 run <pkg> <exe>` work unchanged
on an apt install of Jazzy."""

import ast
import importlib
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON_PACKAGES = sorted(p.parent for p in (ROOT / "src").glob("*/setup.py"))


def console_scripts(setup_py: Path) -> dict[str, str]:
    """Parse the entry_points of a setup.py without executing it."""
    tree = ast.parse(setup_py.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            entries = ast.literal_eval(node.value).get("console_scripts", [])
            return {name.strip(): target.strip() for name, target in (e.split("=", 1) for e in entries)}
    return {}


def test_every_package_has_the_same_skeleton():
    assert {p.name for p in PYTHON_PACKAGES} == {
        "tic_common", "tic_objects", "tic_hand_driver", "tic_tracker", "tic_reactive", "tic_pilco", "tic_recording",
        "tic_bringup", "tic_experiment", "tic_sysid"}
    for package in PYTHON_PACKAGES:
        name = package.name
        assert (package / "resource" / name).is_file(), f"{name}: resource marker missing"
        assert (package / name / "__init__.py").is_file(), f"{name}: python package missing"
        cfg = (package / "setup.cfg").read_text()
        assert f"script_dir=$base/lib/{name}" in cfg and f"install_scripts=$base/lib/{name}" in cfg


@pytest.mark.parametrize("package", [p.name for p in PYTHON_PACKAGES] + ["tic_msgs"])
def test_package_registered_in_ament_index(package):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    prefix = Path(get_package_prefix(package))
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file()
    assert (Path(get_package_share_directory(package)) / "package.xml").is_file()


@pytest.mark.parametrize(
    "package,executable,target",
    [(p.name, exe, target) for p in PYTHON_PACKAGES for exe, target in console_scripts(p / "setup.py").items()],
)
def test_executable_resolves_like_ros2_run(package, executable, target):
    from tic_bringup.cli import resolve_executable

    path = resolve_executable(package, executable)
    assert path.parent.name == package and path.parent.parent.name == "lib"
    assert os.access(path, os.X_OK)
    module_name, function_name = target.split(":")
    module = importlib.import_module(module_name)
    assert callable(getattr(module, function_name)), f"{target} is not callable"


def test_unknown_executable_gives_a_clear_error():
    from tic_bringup.cli import ResolutionError, resolve_executable

    with pytest.raises(ResolutionError, match="no executable 'nope' in package 'tic_bringup'"):
        resolve_executable("tic_bringup", "nope")
    with pytest.raises(ResolutionError, match="not in the ament index"):
        resolve_executable("tic_no_such_package", "x")
