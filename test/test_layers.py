"""The package's layering, checked on the code itself (issue 17).

Statically, from every import statement of `tyre_node/` (module level and inside functions):
- the leaves (`contract`, `files`, `cdr`, `tables`: stdlib only) import nothing of tyre_node; `physics` imports only
  physics and the leaves;
- `core` imports no rclpy, no ROS message package and no ROS adapter (`ros`, `cli`, `demo`);
- `bag` imports no `ros` and no `core`; nothing below `cli` imports `cli`;
- rclpy and the ROS message packages are imported only by the ROS adapter (`ros/`), the ROS
  front ends (`cli/node`, `cli/sim`, the demo, `sim/publisher`) and the one path that really
  serialises message objects (`bag/recorder.serialize_exact`; `fusion/simbags` packs CDR with `cdr`);
- the module-level imports form no cycle;
- no module but `contract.py` spells a `wheels/` topic in a string;
- the product never imports the test tooling (`tools/testing/`), and has no hidden entry point.

Dynamically, in a fresh interpreter: the core's model builder (no torch either), `tyre train`, `tyre mf`,
`tyre bag`, `tyre sim --list`, the simulator's offline path and its bags (`write_sim_bag`) run for real
and leave no rclpy and no ROS message package in `sys.modules`.
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tyre_node"

# Stdlib-only modules every layer may import, physics included.
LEAVES = ("tyre_node.contract", "tyre_node.files", "tyre_node.cdr", "tyre_node.tables")
# Where rclpy or a ROS message package may be imported, and why.
ROS_IMPORTERS = {
    "tyre_node.ros": "the ROS adapter",
    "tyre_node.cli.node": "`tyre node`",
    "tyre_node.cli.sim": "`tyre sim` publishes on ROS",
    "tyre_node.demo": "`tyre demo` drives the running node",
    "tyre_node.sim.publisher": "the simulator's ROS publisher",
    "tyre_node.bag.recorder": "serialize_exact: rclpy message objects -> CDR",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, module_level_only: bool = False) -> set[str]:
    """The absolute names of the modules `path` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    nodes = tree.body if module_level_only else list(ast.walk(tree))
    names: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            names.add(target)
            names.update(f"{target}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return names


def _is_ros(name: str) -> bool:
    top = name.split(".")[0]
    return top in ("rclpy", "rosidl_runtime_py", "rpyutils") or top.endswith(("_msgs", "_interfaces"))


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _violations(rule) -> list[str]:
    found = []
    for module, path in _modules().items():
        for imported in sorted(_imports(path)):
            reason = rule(module, imported)
            if reason:
                found.append(f"{module} imports {imported}: {reason}")
    return found


def test_leaves_import_nothing_of_the_package():
    def rule(module, imported):
        if module in LEAVES and _within(imported, "tyre_node"):
            return "a leaf is stdlib only"
    assert _violations(rule) == []


def test_physics_imports_only_physics_and_the_leaves():
    def rule(module, imported):
        if _within(module, "tyre_node.physics") and _within(imported, "tyre_node") \
                and not _within(imported, "tyre_node.physics") \
                and not any(_within(imported, leaf) for leaf in LEAVES):
            return "physics is the ground floor"
    assert _violations(rule) == []


def test_core_imports_no_ros():
    def rule(module, imported):
        if not _within(module, "tyre_node.core"):
            return None
        if _is_ros(imported):
            return "core is rclpy-free"
        if any(_within(imported, f"tyre_node.{up}") for up in ("ros", "cli", "demo", "sim")):
            return "core sits below the adapters"
    assert _violations(rule) == []


def test_bag_imports_no_ros_adapter():
    def rule(module, imported):
        if _within(module, "tyre_node.bag") and any(_within(imported, f"tyre_node.{up}")
                                                     for up in ("ros", "core", "cli", "demo")):
            return "bag sits below the node"
    assert _violations(rule) == []


def test_rclpy_only_where_ros_is_served_or_messages_serialised():
    def rule(module, imported):
        if _is_ros(imported) and not any(_within(module, allowed) for allowed in ROS_IMPORTERS):
            return "only the ROS adapter and the message-writing paths import ROS"
    assert _violations(rule) == []


def test_only_the_command_line_imports_the_command_line():
    def rule(module, imported):
        if _within(imported, "tyre_node.cli") and not _within(module, "tyre_node.cli") \
                and module != "tyre_node.__main__":
            return "cli/ is the top floor: the layers below use core/ (e.g. core.profiles), never a command"
    assert _violations(rule) == []


def test_the_product_never_imports_the_test_tooling():
    def rule(module, imported):
        if imported.split(".")[0] == "testing":
            return "tools/testing/ is test tooling, not on the product's import path"
    assert _violations(rule) == []


# `if __name__ == "__main__"` only where a process really starts, and why
ENTRY_POINTS = {
    "tyre_node/cli/main.py": "`tyre` (also `python -m tyre_node`, via __main__.py)",
    "tyre_node/bag/writer_process.py": "the recorder's writer process, spawned by Recorder.start()",
}


def test_no_hidden_entry_point():
    found = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
                found.add(str(path.relative_to(ROOT)))
    assert found == set(ENTRY_POINTS)


def test_no_import_cycle():
    modules = _modules()
    graph = {m: sorted(i for i in _imports(p, module_level_only=True) if i in modules and i != m)
             for m, p in modules.items()}
    # a package's __init__ importing its own modules is how a package hands names on, not a cycle
    graph = {m: [i for i in deps if not (p.name == "__init__.py" and _within(i, m))]
             for (m, deps), p in zip(graph.items(), modules.values(), strict=True)}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for dep in graph[node]:
            if state.get(dep) == 1:
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = 2

    for module in graph:
        if module not in state:
            visit(module, [])
    assert cycles == []


def _strings(tree: ast.AST) -> list[ast.AST]:
    """String constants and f-strings, docstrings left out (they may describe the contract)."""
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    inside_fstring = {id(v) for n in ast.walk(tree) if isinstance(n, ast.JoinedStr) for v in n.values}
    return [n for n in ast.walk(tree)
            if (isinstance(n, ast.JoinedStr) or isinstance(n, ast.Constant) and isinstance(n.value, str))
            and id(n) not in docstrings and id(n) not in inside_fstring]


def _text(node: ast.AST) -> str:
    if isinstance(node, ast.Constant):
        return node.value
    return "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)


@pytest.mark.parametrize("folder", ["tyre_node", "tools", "bench"])
def test_no_topic_string_outside_the_contract(folder):
    stray = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        if path == PACKAGE / "contract.py":
            continue
        for node in _strings(ast.parse(path.read_text(encoding="utf-8"))):
            if "wheels/" in _text(node):
                stray.append(f"{path.relative_to(ROOT)}:{node.lineno}: {_text(node)!r}")
    assert stray == []


_OFFLINE = r"""
import json, sys
from pathlib import Path
from tyre_node.cli.main import main

work = Path(sys.argv[1])
bag, tir = sys.argv[2], sys.argv[3]
checks = {}

def ros_modules():
    return sorted(m for m in sys.modules
                  if m.split(".")[0] in ("rclpy", "rosidl_runtime_py", "rpyutils")
                  or m.split(".")[0].endswith(("_msgs", "_interfaces")))

# first, in a clean interpreter: the core builds the node's default bundle (the shipped learned
# fusion) with neither ROS nor torch
from tyre_node.core.models import build_bundle
from tyre_node.core.params import config_from_values
bundle = build_bundle(config_from_values({}), [], 1)
checks["core build_bundle (learned)"] = {
    "exit": 0 if bundle.info.fusion_method == "learned" else 1,
    "ros": ros_modules() + sorted(m for m in sys.modules if m.split(".")[0] == "torch")}

(work / "points.csv").write_text("Fz,kappa,alpha,gamma,phit,Vx,P\n4000,0.05,0.02,0,0,16.7,220000\n")
steps = {
    "tyre mf": ["mf", "--tir", tir, str(work / "points.csv"), "-o", str(work / "mf.csv")],
    "tyre bag info": ["bag", "info", bag],
    "tyre bag export": ["bag", "export", bag, "-o", str(work / "bag.csv")],
    "tyre sim --list": ["sim", "--list"],
    "tyre train": ["train", bag, "--val", bag, "--epochs", "1", "--no-report", "--quiet",
                   "-o", str(work / "fusion.safetensors")],
}
for what, argv in steps.items():
    code = main(argv)
    checks[what] = {"exit": code, "ros": ros_modules()}

from tyre_node.sim import simulate
run = simulate("step_steer", duration=0.5, rate=100.0, seed=1)
checks["sim offline"] = {"exit": 0 if run.channel("slip_angle").shape[0] > 10 else 1, "ros": ros_modules()}

from tyre_node.fusion.simbags import write_sim_bag
written = write_sim_bag(work / "simbags", "braking", duration=0.3, rate=100.0, internal_rate=500.0)
checks["simulator bag (write_sim_bag)"] = {"exit": 0 if (written / "metadata.yaml").is_file() else 1,
                                           "ros": ros_modules()}

import importlib, importlib.util
if importlib.util.find_spec("tyre_node.fit") is not None:  # `tyre fit` (issue 15), once it lands
    for name in ("tyre_node.fit", "tyre_node.cli.fit"):
        importlib.import_module(name)
    checks["tyre fit (import)"] = {"exit": 0, "ros": ros_modules()}
print("CHECKS " + json.dumps(checks))
"""


def test_offline_commands_import_no_ros(tmp_path):
    from tyre_node.fusion.simbags import write_sim_bag

    bag = write_sim_bag(tmp_path, "step_steer", duration=1.0, rate=100.0)
    tir = ROOT / "config" / "tyres" / "PacejkaBook_Defaults.tir"
    proc = subprocess.run([sys.executable, "-c", _OFFLINE, str(tmp_path), str(bag), str(tir)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    line = next((s for s in proc.stdout.splitlines() if s.startswith("CHECKS ")), None)
    assert line is not None, proc.stdout[-2000:] + proc.stderr[-4000:]
    checks = json.loads(line[len("CHECKS "):])
    assert {k: v["exit"] for k, v in checks.items()} == {k: 0 for k in checks}
    assert {k: v["ros"] for k, v in checks.items()} == {k: [] for k in checks}
    assert len(checks) >= 7
