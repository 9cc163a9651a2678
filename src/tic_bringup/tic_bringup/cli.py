"""`tic`: the project's short way to run nodes on the wheel set-up (there is no ros2cli wheel).

    tic run <package> <executable> [args...]   like `ros2 run`: resolves lib/<package>/<executable>
                                               through the ament index, then execs it
    tic list [package]                         executables per package, as `ros2 pkg executables`
    tic record [args...]                       = tic run tic_recording recorder [args...]
    tic replay [args...]                       = tic run tic_recording replay [args...]

It does not shadow `ros2`: on an apt install of Jazzy use `ros2 run` directly.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ALIASES = {
    "record": ("tic_recording", "recorder"),
    "replay": ("tic_recording", "replay"),
}


class ResolutionError(RuntimeError):
    """A package or executable could not be found the way ros2run looks for it."""


def package_prefix(package: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix(package))
    except PackageNotFoundError:
        raise ResolutionError(
            f"package '{package}' is not in the ament index (AMENT_PREFIX_PATH="
            f"{os.environ.get('AMENT_PREFIX_PATH', '')!r}). Run 'make setup' and 'source scripts/env.sh'."
        ) from None


def executables(package: str) -> list[Path]:
    """Executables of a package: the executable files in <prefix>/lib/<package>, as ros2run sees them."""
    lib = package_prefix(package) / "lib" / package
    if not lib.is_dir():
        return []
    return sorted(p for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK))


def resolve_executable(package: str, executable: str) -> Path:
    found = [p for p in executables(package) if p.name == executable]
    if not found:
        names = ", ".join(p.name for p in executables(package)) or "none"
        raise ResolutionError(f"no executable '{executable}' in package '{package}' (it has: {names})")
    return found[0]


def _all_packages() -> list[str]:
    from ament_index_python.packages import get_packages_with_prefixes

    return sorted(name for name in get_packages_with_prefixes() if name.startswith("tic_"))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ALIASES:
        package, executable = ALIASES[argv[0]]
        argv = ["run", package, executable, *argv[1:]]
    parser = argparse.ArgumentParser(prog="tic", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run an executable of a package (like ros2 run)")
    run.add_argument("package")
    run.add_argument("executable")
    run.add_argument("args", nargs=argparse.REMAINDER)
    lst = sub.add_parser("list", help="list the executables of the tic_* packages")
    lst.add_argument("package", nargs="?")
    args = parser.parse_args(argv)
    try:
        if args.command == "list":
            for package in [args.package] if args.package else _all_packages():
                for path in executables(package):
                    print(f"{package} {path.name}")
            return 0
        path = resolve_executable(args.package, args.executable)
    except ResolutionError as error:
        print(f"tic: {error}", file=sys.stderr)
        return 2
    os.execv(str(path), [str(path), *args.args])
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main())
