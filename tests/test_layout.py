"""The layout: one import namespace (``harvest.<room>``), imports pointing upstream only, a wheel that
installs nothing but ``harvest``, and a deployment path that never loads the simulator."""
import ast
import pathlib
import subprocess
import sys
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: Every room, and what it may import of the stack (itself always). Stages point upstream only:
#: perception ← mapping ← planning ← control, with the message basics of ``core`` beneath them all.
STAGES = ("core", "perception", "mapping", "planning", "control")
ALLOWED: dict[str, set[str]] = {
    "core": set(),
    "perception": {"core"},
    "mapping": {"core", "perception"},
    "planning": {"core", "perception", "mapping"},
    "control": {"core", "perception", "mapping", "planning"},
    "bridge": set(STAGES),
    "recordings": set(STAGES) | {"bridge"},
    "sim": set(STAGES),
    # The benches and studies run the application's pieces (a child `harvest controllers`); the CLI
    # registers the experiments by module name only, so there is no import cycle.
    "experiments": set(STAGES) | {"sim", "bridge", "recordings", "app"},
    "app": set(STAGES) | {"sim", "bridge", "recordings"},
}
ROOMS = tuple(ALLOWED)
#: Middleware no stage may import: the stages are library calls, the bus and the files are elsewhere.
MIDDLEWARE = {"zenoh", "mcap", "mcap_protobuf", "foxglove_schemas_protobuf"}
#: The deployment path (`harvest run` against a robot) must run without the simulator installed.
DEPLOYMENT_MODULES = ("harvest.app.pipeline", "harvest.app.run")


def _modules() -> dict[str, pathlib.Path]:
    """harvest.<room>.<module> -> file, for every Python file of every room."""
    out = {}
    for room in ROOMS:
        for path in sorted((ROOT / room).glob("*.py")):
            name = f"harvest.{room}" if path.stem == "__init__" else f"harvest.{room}.{path.stem}"
            out[name] = path
    return out


def _imports(path: pathlib.Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import in the file, function-level ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            # `from harvest.bridge import keys` imports the module harvest.bridge.keys
            out += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names
                    if node.module.startswith("harvest.")]
    return out


def test_every_room_is_a_package_and_nothing_else_is():
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert packages == set(ROOMS), "a top-level folder with an __init__.py that is not a room, or a room without one"
    assert not (ROOT / "harvest").exists() and not (ROOT / "__init__.py").exists()


def test_stack_modules_are_imported_only_as_harvest_rooms():
    """`import perception...` would work from the repository root but load a second copy of the module."""
    bad = []
    for path in (*_modules().values(), *sorted((ROOT / "tests").glob("*.py"))):
        for line, name in _imports(path):
            if name.split(".")[0] in ROOMS:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "\n".join(bad)


def test_imports_point_upstream_only():
    bad = []
    for module, path in _modules().items():
        room = module.split(".")[1]
        for line, name in _imports(path):
            parts = name.split(".")
            if parts[0] == "harvest" and len(parts) > 1 and parts[1] != room and parts[1] not in ALLOWED[room]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {room} may not import {name}")
            if room in STAGES and parts[0] in MIDDLEWARE:
                bad.append(f"{path.relative_to(ROOT)}:{line}: the stage {room} imports {name}")
    assert not bad, "\n".join(bad)


def test_the_deployment_path_never_imports_the_simulator():
    """Transitively, over every import in the stack's files (function-level ones too)."""
    modules = _modules()
    graph = {m: {n for _, n in _imports(p) if n in modules} for m, p in modules.items()}
    for start in DEPLOYMENT_MODULES:
        seen, todo, via = {start}, [start], {start: None}
        while todo:
            m = todo.pop()
            for n in graph[m]:
                if n not in seen:
                    seen.add(n)
                    via[n] = m
                    todo.append(n)
        sim = sorted(m for m in seen if m.startswith("harvest.sim"))
        chain = []
        if sim:
            m = sim[0]
            while m is not None:
                chain.append(m)
                m = via[m]
        assert not sim, f"{start} reaches the simulator: {' <- '.join(chain)}"


def test_the_wheel_installs_only_the_harvest_namespace(tmp_path):
    pytest.importorskip("setuptools")  # a test extra (pyproject.toml); ./dev installs it
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path), str(ROOT)], check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("harvest_stack-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"harvest"}, f"top-level entries besides harvest: {sorted(top - dist_info)}"
    assert "harvest/__init__.py" not in names                       # a namespace package
    rooms = {n.split("/")[1] for n in names if n.startswith("harvest/")}
    assert rooms == set(ROOMS)
    assert "harvest/app/cli.py" in names and not any("tests" in n.split("/") for n in names)
    (entry_points,) = [n for n in names if n.endswith("entry_points.txt")]
    assert "harvest = harvest.app.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()
