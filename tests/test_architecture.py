"""The house rules, checked on the source: arrows point down, small modules, small functions.

The layers (README, "Architecture"): model -> design -> controller -> simulate / codegen /
verify -> design job -> examples -> CLI. A module may import from its own layer and the ones
below, never from a higher one (the package's ``__init__`` re-exports everything and is exempt).
"""

from __future__ import annotations

import ast
from pathlib import Path

import dobsym

PKG = Path(dobsym.__file__).resolve().parent

#: layer of every module of the package (a sub-package counts as one module)
LAYERS: dict[str, int] = {
    # 0: foundations
    "errors": 0, "_validation": 0, "_linalg": 0, "_version": 0,
    "templates": 0,  # package data: the C templates (codegen/templates in the source tree)
    # 1: model
    "model": 1, "plant": 1, "noise": 1,
    "_interop_model": 1,  # python-control interop: StateSpace, nlsys
    # 2: design
    "_dobc": 2, "preview": 2, "ocp": 2, "observer": 2, "lmi": 2, "predictor": 2,
    "stability": 2, "_placement": 2, "_dobc_sampled": 2, "_discrete_eso": 2,
    "_lmi_discrete": 2, "_lmi_search": 2,
    "_dobc_reference": 2, "_reference_filter": 2,
    # 3: controller
    "_controller_base": 3, "_controller": 3,
    "_interop_controller": 3,  # a controller as a python-control system
    "_controller_io": 3, "_runtime": 3, "_predictor_step": 3,  # reference, limits, runtime
    # 4: engine: simulation, C generation and verification
    "_simloop": 4, "_simulate": 4, "codegen": 4, "verify": 4,
    "_integrator": 4, "_jitcache": 4,
    "_tuning": 4, "_tuning_loop": 4, "_tuning_space": 4,  # differentiable tuning (issue 16)
    "campaigns": 4, "_campaign_cache": 4, "_campaign_result": 4, "_campaign_loop": 4,
    # 5: the design job
    "design_schema": 5, "design_job": 5, "design_report": 5, "design_io": 5,
    # 6: the thesis case studies
    "examples": 6,
    # 7: the command
    "cli": 7,
}
LAYER_NAMES = ["foundations", "model", "design", "controller", "engine", "design job",
               "examples", "CLI"]
MAX_MODULE_LINES = 700
MAX_FUNCTION_LINES = 100  # code lines: from ``def`` to the end, the docstring not counted


def _modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _top_module(path: Path) -> str:
    """The first component below the package: ``stability/_loop.py`` -> ``stability``."""
    return path.relative_to(PKG).with_suffix("").parts[0]


def _imported_modules(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, top-level dobsym module) of every import of a dobsym module in ``path`` (or in
    ``source`` as if it stood there), including imports inside functions."""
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
            if len(target) == 1:  # from dobsym import x, y: each name is a module or a symbol
                names = [a.name for a in node.names]
                for nm in names:
                    out.append((node.lineno, nm if nm in LAYERS else "__init__"))
            else:
                out.append((node.lineno, target[1]))
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "dobsym":
                    out.append((node.lineno, parts[1] if len(parts) > 1 else "__init__"))
    return out


def test_every_module_has_a_layer():
    missing = {_top_module(p) for p in _modules()} - set(LAYERS) - {"__init__"}
    assert not missing, f"give these modules a layer in LAYERS: {sorted(missing)}"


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


def test_the_checker_sees_an_upward_import():
    # the walk must catch an import inside a function, relative or absolute
    src = ("from .. import _dobc\n"
           "def f():\n    from ..examples import maglev\n    import dobsym.cli\n")
    found = _imported_modules(PKG / "stability" / "_probe.py", src)
    assert sorted(found) == [(1, "_dobc"), (3, "examples"), (4, "cli")]


def test_no_module_over_700_lines():
    big = {str(p.relative_to(PKG)): n for p in _modules()
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"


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
