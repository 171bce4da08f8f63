"""The package's layers (docs/architecture.md): imports go one way, and no module imports itself back.

Read from the sources with ``ast`` (every import, also those inside functions), so a
rule broken by a lazy import fails too.
"""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "betweener"
ADDON = ROOT / "blender"

# each layer may import itself and the layers listed for it; the modules at the top of the
# package (cli, bench, ...) may import any layer
LAYERS = {
    "core": set(),
    "formats": {"core"},
    "data": {"core", "formats"},
    "models": {"core", "formats", "data"},
    "rig": {"core", "formats", "data", "models"},
    "evaluation": {"core", "formats", "data", "models", "rig"},
    "training": {"core", "formats", "data", "models", "rig", "evaluation"},
    "server": {"core", "formats", "data", "models", "rig"},
}


def _module_name(path: Path, root: Path, package: str) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((package, *parts))


def _imports(path: Path, module: str, is_package: bool) -> set[str]:
    """Every module of the package that ``path`` imports, as full dotted names."""
    found = set()
    base = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                prefix = ".".join(base[:len(base) - node.level + 1])
                target = f"{prefix}.{node.module}" if node.module else prefix
            else:
                target = node.module
            if node.module:  # `from . import module` imports the module, not its package
                found.add(target)
            found.update(f"{target}.{a.name}" for a in node.names)  # `from pkg import module`
    return found


def _graph(root: Path, package: str) -> dict[str, set[str]]:
    modules = {_module_name(p, root, package): p for p in root.rglob("*.py") if "__pycache__" not in p.parts}
    return {m: {i for i in _imports(p, m, p.name == "__init__.py") if i in modules and i != m}
            for m, p in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else None


def test_every_subpackage_is_a_layer():
    subpackages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    assert subpackages == set(LAYERS)


def test_package_imports_follow_the_layers():
    wrong = []
    for module, imports in _graph(PACKAGE, "betweener").items():
        layer = _layer(module)
        if layer is None:
            continue  # the package's top: the command line and the benchmarks use every layer
        for target in imports:
            other = _layer(target)
            if other is None or (other != layer and other not in LAYERS[layer]):
                wrong.append(f"{module} imports {target}")
    assert not wrong, "imports against the layers:\n" + "\n".join(sorted(wrong))


def test_package_has_no_import_cycle():
    assert _cycle(_graph(PACKAGE, "betweener")) is None


def test_addon_has_no_import_cycle_and_keeps_its_order():
    graph = _graph(ADDON, "addon")
    assert _cycle(graph) is None
    doc = ast.get_docstring(ast.parse((ADDON / "__init__.py").read_text()))
    match = re.search(r"Layers \(each imports only those before it\):\s*([\w ,\n]+?)\.?\n\n", doc + "\n\n")
    assert match, "blender/__init__.py states its layers"
    order = [name.strip() for name in match.group(1).replace("\n", " ").split(",")]
    rank = {f"addon.{name}": i for i, name in enumerate(order)}
    for module, imports in graph.items():
        if module == "addon":
            continue
        assert module in rank, f"{module} is missing from the add-on's layers"
        for target in imports:
            assert rank[target] < rank[module], f"{module} imports {target}, which comes after it"


@pytest.mark.parametrize("graph, cycle", [
    ({"a": {"b"}, "b": {"a"}}, ["a", "b", "a"]),
    ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
])
def test_cycle_finder(graph, cycle):
    assert _cycle(graph) == cycle


def test_layer_rule_catches_an_upward_import(tmp_path):
    pkg = tmp_path / "betweener"
    for name, text in {"__init__.py": "", "core/__init__.py": "", "core/a.py": "from betweener.rig import b\n",
                       "rig/__init__.py": "", "rig/b.py": ""}.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    graph = _graph(pkg, "betweener")
    assert "betweener.rig.b" in graph["betweener.core.a"]
    assert "rig" not in LAYERS["core"]


def _run_installed(tmp_path, args, **env):
    """Run ``python -m betweener ARGS`` from a copy of the package alone, as a wheel installs it:
    no repository around it (so no models/ or blender/ beside it)."""
    import os
    import shutil
    import subprocess
    import sys

    site = tmp_path / "site-packages"
    if not site.exists():
        shutil.copytree(PACKAGE, site / "betweener", ignore=shutil.ignore_patterns("__pycache__"))
    environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "BETWEENER_MODELS")}
    return subprocess.run([sys.executable, "-m", "betweener", *args], cwd=tmp_path, capture_output=True, text=True,
                          env={**environ, "PYTHONPATH": str(site), **env}, timeout=300)


def test_the_installed_package_finds_the_bundled_model_by_path_or_folder(tmp_path):
    """Issue 18: installed without a checkout, the package says where the bundled model is
    looked for, and finds it through BETWEENER_MODELS or --checkpoint."""
    missing = _run_installed(tmp_path, ["info"])
    assert missing.returncode == 1 and "BETWEENER_MODELS" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1
    by_folder = _run_installed(tmp_path, ["info", "--json"], BETWEENER_MODELS=str(ROOT / "models"))
    assert by_folder.returncode == 0, by_folder.stderr
    by_path = _run_installed(tmp_path, ["info", "--checkpoint", str(ROOT / "models" / "skel-betweener-bn2.pt")])
    assert by_path.returncode == 0 and "21 joints" in by_path.stdout


MAX_FUNCTION_LINES = 80


def test_no_function_is_longer_than_80_lines():
    long = []
    for folder in (PACKAGE, ADDON, ROOT / "scripts", ROOT / "benchmarks"):
        for path in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, "split these:\n" + "\n".join(long)
