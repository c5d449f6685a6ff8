"""The house rules, checked on the source: the folders are the layers, arrows point down.

The layers (README, "Architecture"): model -> design -> controller -> engine -> deploy / design
job -> examples -> CLI, one sub-package per concept. Across sub-packages a file imports only what
the other sub-package's ``__init__`` exports, never a ``_``-name and never from a higher layer;
the sub-packages import each other without a circle. Within a sub-package, files share names
freely. Run this file as a script to print the import graph of the tree.
"""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import dobsym

PKG = Path(dobsym.__file__).resolve().parent

#: layer of every top-level component of the package: a sub-package or a single module
LAYERS: dict[str, int] = {
    # 0: foundations (shared by every layer, private modules included)
    "errors": 0, "_validation": 0, "_linalg": 0, "_version": 0, "_moved": 0, "_persist": 0,
    "templates": 0,  # package data: the C templates (codegen/templates in the source tree)
    # 1: model
    "model": 1, "noise": 1,
    # 2: design
    "feedback": 2, "ocp": 2, "observer": 2, "lmi": 2, "predictor": 2, "stability": 2,
    # 3: controller
    "controllers": 3,
    # 4: engine
    "simulation": 4, "campaigns": 4, "tuning": 4,
    # 5: deploy and the design job
    "deploy": 5, "job": 5,
    # 6: the thesis case studies
    "examples": 6,
    # 7: the command
    "cli": 7,
}
LAYER_NAMES = ["foundations", "model", "design", "controller", "engine", "deploy / design job",
               "examples", "CLI"]
#: the foundations' private modules are the shared helpers (STYLE.md): importable by all
SHARED = {name for name, layer in LAYERS.items() if layer == 0}
MAX_FUNCTION_LINES = 100  # code lines: from ``def`` to the end, the docstring not counted
#: files over REVIEW_LINES lines, each with why it is one concept (a seam, not a size, splits)
REVIEW_LINES = 600
REVIEWED: dict[str, str] = {
    "predictor.py": "the DOBP of Thm 5.2.1 and the two baseline predictors it is compared with "
                    "(Sec. 5.3), one result type",
    "ocp.py": "the three independent routes to the preview OCP (3.1): transcription, "
              "shooting, backward sweep, and the closed-loop cost they are checked by",
    "controllers/_controller.py": "the two controller kinds and their factories",
    "simulation/_simulate.py": "simulate: its argument checks, setup and result",
    "feedback/_dobc.py": "Thm 3.3.1 (continuous) and the rejection baseline (3.24)",
    "feedback/_preview.py": "the preview-optimal control (3.9) and its trajectory",
    "campaigns/_campaign.py": "campaign: the fan-out over engines and the chunk cache use",
    "tuning/_tune.py": "tune: the problem, the objective and the optimizer loop",
    "lmi/_continuous.py": "the LMI regions and Lemma 3.4.1",
    "observer/_eso.py": "the high-order ESO (3.17a)/(3.18) and its gain designs: placement, "
                        "bandwidth, Kalman, discretization",
    "controllers/_base.py": "the one SampledController interface and what every kind shares",
}


def _modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _top_module(path: Path) -> str:
    """The first component below the package: ``stability/_loop.py`` -> ``stability``."""
    return path.relative_to(PKG).with_suffix("").parts[0]


def _is_subpackage(name: str) -> bool:
    return (PKG / name).is_dir()


def _imports(path: Path, source: str | None = None) -> list[tuple[int, list[str], list[str]]]:
    """(line, absolute dotted target, imported names) of every import of a dobsym module in
    ``path`` (or in ``source`` as if it stood there), including imports inside functions."""
    tree = ast.parse(path.read_text(encoding="utf-8") if source is None else source)
    rel = path.relative_to(PKG).with_suffix("").parts
    package = ["dobsym", *rel[:-1]]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = [*base, *(node.module.split(".") if node.module else [])]
            else:
                target = (node.module or "").split(".")
            if target[0] != "dobsym":
                continue
            names = [a.name for a in node.names]
            if len(target) == 1:  # from dobsym import x: each name a component or a symbol
                for nm in names:
                    if nm in LAYERS:
                        out.append((node.lineno, ["dobsym", nm], []))
                    else:
                        out.append((node.lineno, ["dobsym"], [nm]))
            elif len(target) == 2 and _is_subpackage(target[1]):
                # from ..pkg import x: x is a name of pkg's __init__ or one of its modules
                mods = [nm for nm in names if (PKG / target[1] / f"{nm}.py").exists()]
                if mods:
                    out += [(node.lineno, [*target, nm], []) for nm in mods]
                if len(mods) < len(names):
                    out.append((node.lineno, target, [nm for nm in names if nm not in mods]))
            else:
                out.append((node.lineno, target, names))
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "dobsym":
                    out.append((node.lineno, parts, []))
    return out


def _imported_modules(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, top-level component) of every dobsym import in ``path``."""
    return [(line, t[1] if len(t) > 1 else "__init__") for line, t, _ in _imports(path, source)]


def package_graph() -> dict[str, dict[str, int]]:
    """component -> {imported component: number of import statements}, the root excluded."""
    graph: dict[str, dict[str, int]] = {}
    for path in _modules():
        here = _top_module(path)
        if here == "__init__":
            continue
        edges = graph.setdefault(here, {})
        for _, target in _imported_modules(path):
            if target not in (here, "__init__"):
                edges[target] = edges.get(target, 0) + 1
    return graph


def test_every_module_has_a_layer():
    missing = {_top_module(p) for p in _modules()} - set(LAYERS) - {"__init__", "model_files"}
    assert not missing, f"give these components a layer in LAYERS: {sorted(missing)}"


def test_imports_point_down():
    bad = []
    for path in _modules():
        if path.name == "__init__.py" and path.parent == PKG:
            continue  # the package root re-exports every layer
        here = _top_module(path)
        for line, target in _imported_modules(path):
            if target == here:
                continue
            if target == "__init__":
                bad.append(f"{path.relative_to(PKG)}:{line} imports the package root")
                continue
            if LAYERS[target] > LAYERS[here]:
                bad.append(f"{path.relative_to(PKG)}:{line}: {here} ({LAYER_NAMES[LAYERS[here]]}) "
                           f"imports {target} ({LAYER_NAMES[LAYERS[target]]})")
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(bad)


def _private_crossings(path: Path, source: str | None = None) -> list[str]:
    here = _top_module(path)
    bad = []
    for line, target, names in _imports(path, source):
        other = target[1] if len(target) > 1 else "__init__"
        if other in (here, "__init__") or other in SHARED:
            continue
        where = f"{path.relative_to(PKG)}:{line}"
        if len(target) > 2:
            bad.append(f"{where} imports the module {'.'.join(target)} of another sub-package")
            continue
        module = importlib.import_module(".".join(target))
        for nm in names:
            if nm.startswith("_"):
                bad.append(f"{where} imports the private name {nm} from {'.'.join(target)}")
            elif _is_subpackage(other) and nm not in getattr(module, "__all__", ()):
                bad.append(f"{where} imports {nm}, which {'.'.join(target)} does not export")
    return bad


def test_no_private_import_across_subpackages():
    bad = [b for path in _modules() if not (path.name == "__init__.py" and path.parent == PKG)
           for b in _private_crossings(path)]
    assert not bad, "imports past another sub-package's __init__:\n" + "\n".join(bad)


def _cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in graph.get(node, {}):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_circle_between_subpackages():
    found = _cycle(package_graph())
    assert found is None, "sub-packages import each other in a circle: " + " -> ".join(found)


def test_the_checker_sees_what_it_forbids():
    # an upward import inside a function, relative or absolute
    src = ("from .. import feedback\n"
           "def f():\n    from ..examples import maglev\n    import dobsym.cli\n")
    found = _imported_modules(PKG / "stability" / "_probe.py", src)
    assert sorted(found) == [(1, "feedback"), (3, "examples"), (4, "cli")]
    # a private module, a private name, a name the __init__ does not export
    src = ("from ..simulation._loop import build_loop\n"
           "from ..feedback import _dobc\n"
           "from ..observer import ESO, _placement\n"
           "from ..simulation import build_loop, simulate\n"
           "from ..predictor import _check_history\n")
    bad = _private_crossings(PKG / "campaigns" / "_probe.py", src)
    assert [b.split(" ", 1)[1] for b in bad] == [
        "imports the module dobsym.simulation._loop of another sub-package",
        "imports the module dobsym.feedback._dobc of another sub-package",
        "imports the module dobsym.observer._placement of another sub-package",
        "imports the private name _check_history from dobsym.predictor",
    ]
    assert _cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b": 1}, "b": {}, "c": {"a": 1}}) is None


def test_long_files_are_reviewed():
    # a file over REVIEW_LINES lines is not squeezed: it is listed with the concept it holds
    long = {str(p.relative_to(PKG)): n for p in _modules()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > REVIEW_LINES}
    unreviewed = sorted(set(long) - set(REVIEWED))
    assert not unreviewed, f"files over {REVIEW_LINES} lines not in REVIEWED: " + ", ".join(
        f"{k} ({long[k]})" for k in unreviewed)
    stale = sorted(set(REVIEWED) - set(long))
    assert not stale, f"REVIEWED lists files that are no longer long: {stale}"


def _code_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from ``def`` to the function's last line, its docstring not counted."""
    n = (node.end_lineno or node.lineno) - node.lineno + 1
    first = node.body[0]
    if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
            and isinstance(first.value.value, str)):
        n -= (first.end_lineno or first.lineno) - first.lineno + 1
    return n


def test_no_function_over_100_lines():
    long = []
    for path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _code_lines(node)
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(PKG)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


def test_no_public_function_shadows_a_module():
    import types

    shadowed = [f"{pkg.__name__}.{name}" for pkg in (dobsym, dobsym.examples)
                for name in pkg.__all__
                if not isinstance(getattr(pkg, name), types.ModuleType)
                and ((Path(pkg.__file__).parent / f"{name}.py").exists()
                     or (Path(pkg.__file__).parent / name).is_dir())]
    assert not shadowed, f"public names that are also module names: {shadowed}"
    for name in ("dobc", "controller", "simulate"):  # the three that used to be both
        assert callable(getattr(dobsym, name)) and not (PKG / f"{name}.py").exists()


def _print_graph() -> None:  # pragma: no cover - the script mode
    graph = package_graph()
    for layer, title in enumerate(LAYER_NAMES):
        names = sorted(n for n, v in LAYERS.items() if v == layer and n in graph)
        for n in names:
            kind = "/" if _is_subpackage(n) else ".py"
            order = sorted(graph[n].items(), key=lambda kv: (LAYERS[kv[0]], kv[0]))
            arrows = ", ".join(f"{t} ({c})" for t, c in order)
            print(f"[{layer} {title}] {n}{kind} -> {arrows or '-'}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_print_graph())
