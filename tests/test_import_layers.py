"""Stages depend downward only, no cycles:
datasets <- synth <- segmentation <- curation <- models <- evaluation <- protocols <- methods <- run <- export
<- claims <- report <- api <- cli. ``methods`` are the zoo's shipped plugins: the stages above reach them only
through the registry's entry points, never by import.

``claims`` (the paper's claims: each one's run plan, analysis and verdict rule, and the Claims page) sits
below ``report``: the report writes that page for ``--claims`` and applies claim 8's rule to its own rows;
what both draw with (figures, inline Markdown) is the base module ``publish``.

``datasets`` reads each dataset's layout (splits, units, images, identity) for the stages above it;
segmentation (``supbench masks``) runs before curation and reads datasets through it, never through
curation.

Imports are read from the source (function-level imports included, ``if TYPE_CHECKING:`` blocks
left out, since they never run), so a lazy import cannot hide a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "supnerf_bench"
# Shared helpers below every stage; each stage may import the ones before it.
LAYERS = [
    "base",
    "datasets",
    "synth",
    "segmentation",
    "curation",
    "models",
    "evaluation",
    "protocols",
    "methods",
    "run",
    "export",
    "claims",
    "report",
    "command_options",
    "api",
    "cli",
]
BASE = {
    "arrow_rows",
    "fileio",
    "geometry",
    "hardware",
    "parallel",
    "ray_engine",
    "masks",
    "formats",
    "options",
    "publish",
    "__init__",
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _runtime_imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("supnerf_bench"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base if is_package else base[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("supnerf_bench"):
                # "from pkg import name" may name a submodule: both are candidates, _graph keeps modules.
                found.add(target)
                found.update(f"{target}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        targets = _runtime_imports(ast.parse(path.read_text()), name, path.name == "__init__.py")
        # "from pkg import mod" names a module: resolve each target to the longest module it names.
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def _layer(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    return LAYERS.index("base") if top in BASE else LAYERS.index(top)


def test_every_module_belongs_to_a_layer():
    for m in _graph():
        _layer(m)  # raises ValueError for a module of no known stage


def test_stages_import_downward_only():
    bad = [f"{a} imports {b}" for a, deps in _graph().items() for b in deps if _layer(b) > _layer(a)]
    assert not bad, "upward imports:\n" + "\n".join(sorted(bad))


def test_segmentation_reads_datasets_not_curation():
    # Stated on its own as well: the layer order above forbids it, and this names the rule.
    bad = [
        f"{a} imports {b}"
        for a, deps in _graph().items()
        if a.startswith("supnerf_bench.segmentation")
        for b in deps
        if b.startswith("supnerf_bench.curation")
    ]
    assert not bad, "\n".join(sorted(bad))


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def strongconnect(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            # No exemption, package inits included: an __init__ that re-exports a submodule which imports the
            # package back is a cycle like any other (import the submodule by its own path instead).
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            strongconnect(v)
    return cycles


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {cycles}"


def test_a_package_init_cycle_is_a_cycle():
    """The report's former cycle (pages -> the report package -> its api -> pages) is found, not exempted."""
    graph = {
        "supnerf_bench.report": {"supnerf_bench.report.api"},
        "supnerf_bench.report.api": {"supnerf_bench.report.pages"},
        "supnerf_bench.report.pages": {"supnerf_bench.report"},
    }
    assert _cycles(graph) == [sorted(graph)]


def test_the_walker_sees_a_known_cycle(tmp_path):
    # The checker itself: a lazy import inside a function still counts, TYPE_CHECKING does not.
    tree = ast.parse(
        "def f():\n    from supnerf_bench.run import driver\n"
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from supnerf_bench.report import api\n"
    )
    assert _runtime_imports(tree, "supnerf_bench.x", False) == {"supnerf_bench.run", "supnerf_bench.run.driver"}


def test_commands_that_need_no_network_start_without_torch():
    """Parsing any command line, writing the world, curating and reporting load no torch: each
    ``supbench`` process of the demo would otherwise spend seconds importing it for nothing."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from supnerf_bench.cli import build_parser\n"
        "build_parser().parse_args(['run', '--method', 'supnerf', '--out', 'x'])\n"
        "import supnerf_bench.synth.generate, supnerf_bench.curation.api, supnerf_bench.curation.inspect\n"
        "import supnerf_bench.report, supnerf_bench.claims.page, supnerf_bench.run.folder\n"
        "print(sorted(m for m in ('torch', 'torchvision') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_curate_end_to_end_loads_none_of_torch_pandas_matplotlib_or_sklearn(nuscenes_root, tmp_path):
    """``supbench curate`` writes its Parquet shards from buffers (pyarrow's own conversion imports
    pandas), reads them back shard by shard (pyarrow.dataset imports pandas) and imports the devkit
    without its explorer's matplotlib and sklearn: about 1 s of every call on the 2-core machine."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from supnerf_bench.cli import main\n"
        f"rc = main(['curate', 'nuscenes', '--dataroot', {str(nuscenes_root)!r}, '--split', 'all',\n"
        f"           '--out', {str(tmp_path / 'table')!r}, '--workers', '1', '--quiet'])\n"
        "print(rc, sorted(m for m in ('torch', 'pandas', 'matplotlib', 'sklearn', 'scipy') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().split("\n")[-1] == "0 []", out.stdout + out.stderr
    assert (tmp_path / "table" / "manifest.json").is_file()
