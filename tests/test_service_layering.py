"""The service's imports: nothing in service/ or tools/ imports benchmarks (the `cadence bench` command only hands
over to it), and the service never imports tools (the demo and the load test sit on top of it, not inside)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> list[tuple[str, str]]:
    """(module imported, enclosing function or "<module>") for every import statement of a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: list[tuple[str, str]] = []

    def visit(node: ast.AST, scope: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else scope
            if isinstance(child, ast.Import):
                found.extend((a.name, scope) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module:
                found.append((child.module, scope))
            visit(child, inner)

    visit(tree, "<module>")
    return found


def test_service_and_tools_do_not_import_benchmarks_and_service_does_not_import_tools():
    offenders = []
    for folder in ("service", "tools"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for module, scope in _imports(path):
                top = module.split(".")[0]
                if top == "benchmarks" and not (rel == "service/cli.py" and scope == "main"):
                    offenders.append(f"{rel} ({scope}) imports {module}")
                if folder == "service" and top == "tools" and not (rel == "service/cli.py" and scope == "main"):
                    offenders.append(f"{rel} ({scope}) imports {module}")
    assert offenders == []
    # and the one allowed hand-over is really there: `cadence bench` and `cadence demo` dispatch from main()
    cli = {(m, s) for m, s in _imports(ROOT / "service" / "cli.py")}
    assert ("benchmarks.profile", "main") in cli and ("tools.demo", "main") in cli


def test_no_module_imports_another_modules_private_names():
    """A helper one module needs from another is public there (service.tasks for the compute workers' shared
    pieces), not an underscore name reached into."""
    offenders = []
    for folder in ("service", "tools"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            own = rel[:-3].replace("/", ".").removesuffix(".__init__")
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in (
                    "service",
                    "tools",
                ):
                    private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                    if private and node.module != own:
                        offenders.append(f"{rel} imports {private} from {node.module}")
    assert offenders == []
