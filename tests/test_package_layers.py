"""The packages import in one direction only: tic_common (pure helpers and the nodes' main() edges) and
tic_objects at the bottom, the graph (tic_bringup) above the nodes' packages, and the experiment
(tic_experiment: runner, statistics, report, and the tools that need both the simulator and the
reactive loop, slip calibration and gain sweep) on top. Read from the
sources' import statements (ast), so a lazy import inside a function counts too."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
# What each package may import of the project's packages (tic_msgs: interfaces, and tic_common: the nodes'
# main() edges, importable by every node package).
ALLOWED = {
    "tic_common": set(),
    "tic_objects": {"tic_common"},            # the file loader (tic_common.files)
    "tic_pilco": set(),
    "tic_recording": {"tic_msgs", "tic_common"},
    # reflex_in_process runs the slip law from its one home in the hand's process (tic_reactive imports
    # neither: no cycle)
    "tic_hand_driver": {"tic_objects", "tic_msgs", "tic_common", "tic_reactive"},
    # the tracker's accuracy tool renders with tic_hand_driver's camera_model; the marker_layout section's
    # schema is tic_objects' (one schema for object files and layout files)
    "tic_tracker": {"tic_msgs", "tic_common", "tic_objects", "tic_hand_driver"},
    "tic_reactive": {"tic_msgs", "tic_common"},
    # the graph: launch, executor, learner node and the learning loop they share
    "tic_bringup": {"tic_pilco", "tic_msgs", "tic_recording", "tic_common"},
    # the experiment sits above the graph it runs (never the other way round)
    "tic_experiment": {"tic_bringup", "tic_objects", "tic_hand_driver", "tic_tracker", "tic_reactive", "tic_pilco",
                       "tic_msgs", "tic_recording", "tic_common"},
    # identification: replays hand_model, reads recordings, records excitation with the reflex; excite_graph
    # sends the excitation through the graph (tic_bringup's client machinery, tic_pilco's schedule policy)
    "tic_sysid": {"tic_objects", "tic_hand_driver", "tic_recording", "tic_reactive", "tic_msgs", "tic_common",
                  "tic_bringup", "tic_pilco"},
}


def project_imports(package: str) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for name in names:
                top = name.split(".")[0]
                if top.startswith("tic_") and top != package:
                    found.setdefault(top, set()).add(path.name)
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_lies_below_it(package):
    if not (SRC / package).is_dir():
        pytest.skip(f"{package} not in this tree")
    wrong = {other: files for other, files in project_imports(package).items() if other not in ALLOWED[package]}
    assert not wrong, f"{package} imports {wrong}; allowed: {sorted(ALLOWED[package])}"


def test_the_import_graph_has_no_cycle():
    graph = {p: set(project_imports(p)) & set(ALLOWED) for p in ALLOWED if (SRC / p).is_dir()}
    state: dict[str, str] = {}

    def visit(node, path):
        state[node] = "open"
        for other in graph.get(node, ()):
            assert state.get(other) != "open", f"import cycle: {' -> '.join(path + [other])}"
            if other not in state:
                visit(other, path + [other])
        state[node] = "done"

    for package in graph:
        if package not in state:
            visit(package, [package])
