"""The layers of docs/architecture.md, enforced from the source (ast), type-only imports too.

    runner    hil.runner, hil.scenario, hil.inprocess, hil.sitl, hil.verdict,
              hil.progress, hil.__main__, tools.*
    process   autopilot.*  |  plant_sim.*        (neither imports the other)
    shared    vehicles.*: the vehicle description both read; and the links, every
              other hil module: CAN database and transports, MAVLink and .tlog,
              the sensor link, clocks, units, configuration

A module imports only its own layer or those below, and the module graph has no
cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("autopilot", "plant_sim", "hil", "tools", "vehicles")
RUNNER_HIL = {"runner", "scenario", "inprocess", "sitl", "verdict", "progress", "__main__"}
#: The vehicle description and the links are one layer: the description is read from
#: TOML with hil.config, and the sensor link encodes the description's state vector.
LINKS = VEHICLE = 0
PROCESS, RUNNER = 1, 2


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


MODULES = _modules()


def layer(module: str) -> int:
    top, _, rest = module.partition(".")
    if top == "hil":
        return RUNNER if rest.split(".")[0] in RUNNER_HIL else LINKS
    return {"vehicles": VEHICLE, "autopilot": PROCESS, "plant_sim": PROCESS}.get(top, RUNNER)


def imports(module: str) -> set[str]:
    """The project's modules ``module`` imports (a name imported from a package that is
    itself a module counts as that module)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in out if m in MODULES and m != module}


GRAPH = {m: imports(m) for m in MODULES}


def test_nothing_below_imports_what_is_above() -> None:
    wrong = [
        f"{m} ({layer(m)}) imports {i} ({layer(i)})"
        for m, deps in GRAPH.items()
        for i in sorted(deps)
        if layer(i) > layer(m)
    ]
    assert not wrong, "\n".join(wrong)


def test_the_two_processes_share_no_code_but_the_layers_below() -> None:
    wrong = [
        f"{m} imports {i}"
        for m, deps in GRAPH.items()
        for i in deps
        if layer(m) == PROCESS and layer(i) == PROCESS and m.split(".")[0] != i.split(".")[0]
    ]
    assert not wrong, "\n".join(wrong)


def test_there_is_no_import_cycle() -> None:
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for i in sorted(GRAPH[m]):
            if state.get(i) == 1:
                cycle = [*path[path.index(i) :], i]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if i not in state:
                visit(i, [*path, i])
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [m])


def test_the_rules_see_the_layers() -> None:
    # The checker itself: each layer is populated and known imports are found.
    assert {layer(m) for m in MODULES} == {LINKS, PROCESS, RUNNER}
    assert "hil.can_db" in GRAPH["plant_sim.servo_nodes"]
    assert "vehicles" in GRAPH["plant_sim.submarine"]
    assert layer("hil.runner") == RUNNER and layer("hil.mavlink") == LINKS
