"""House style: ``ruff check`` and ``ruff format`` are clean over the whole tree."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ruff(*args):
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_ruff_check_is_clean():
    proc = _ruff("check", ".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_format_is_clean():
    proc = _ruff("format", "--check", ".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _package_imports() -> dict[str, set[str]]:
    """Module → the package modules it imports (top-level, lazy and TYPE_CHECKING alike)."""
    import ast

    pkg = ROOT / "lqgobs_drake"
    modules = {}
    for path in pkg.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for target in targets:
                if target in modules and target != name:
                    graph[name].add(target)
    return graph


def test_no_import_cycles_lazy_imports_included():
    graph = _package_imports()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, [*stack, nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    # (Checked against the tree before the layout change: it finds its two cycles.)
    assert not cycles, cycles
    assert len(graph) > 40  # the walk saw the package


def test_the_project_cites_the_paper_and_its_own_docs_only():
    import re

    pattern = re.compile(r"\bSPEC\b|\bissue \d|\(issue|shared/")
    paths = [*(ROOT / "lqgobs_drake").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]
    paths += [
        *(ROOT / "notebooks").glob("*.ipynb"),
        ROOT / "README.md",
        *(ROOT / "docs").glob("*.md"),
    ]
    paths += [*(ROOT / "diagrams").glob("*.py")]
    found = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in paths
        if p != Path(__file__)
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert not found, found


def test_no_private_name_is_imported_across_modules():
    # A name with a leading underscore is its module's own; another module that needs it
    # gets a public name (or a documented interface object) instead.
    import ast

    found = []
    for path in sorted((ROOT / "lqgobs_drake").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                found += [
                    f"{path.relative_to(ROOT)}: {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert not found, found


def test_the_core_is_laid_out_by_concern():
    # The core's modules live in its subpackages (model, geometry, obstacle, moving,
    # selection, kernels); the compiled kernels, and only they, import numba.
    core = ROOT / "lqgobs_drake" / "core"
    assert [p.name for p in core.glob("*.py")] == ["__init__.py"]
    subpackages = {p.parent.name for p in core.glob("*/__init__.py")}
    assert subpackages == {"model", "geometry", "obstacle", "moving", "selection", "kernels"}
    package = ROOT / "lqgobs_drake"
    numba_users = set()
    for path in package.rglob("*.py"):
        text = path.read_text()
        if "import numba" in text or "from numba" in text:
            numba_users.add(path.relative_to(package).as_posix())
    assert numba_users and all(u.startswith("core/kernels/") for u in numba_users), numba_users


def test_every_kernel_is_compiled_through_the_package_jit():
    # numba's own cache (``njit(cache=True)``) writes machine code beside the module, inside
    # the installed package; ``core.kernels.jit.jit`` caches in the per-user folder instead.
    kernels = ROOT / "lqgobs_drake" / "core" / "kernels"
    for path in kernels.glob("*.py"):
        if path.name == "jit.py":
            continue
        text = path.read_text()
        assert "njit" not in text and "numba.jit" not in text, path.name
