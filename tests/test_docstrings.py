"""Every parameter of the public API is documented, every public function points to its
neighbours, and the library cites the thesis, not the tracker (STYLE.md, "API" and "Tooling").

Modelled on python-control's ``test_parameter_docs``: for each function and class exported in
``dobsym.__all__`` the signature is compared with the ``Parameters`` section of its numpydoc
docstring, parsed here (no numpydoc dependency). A class is checked on its constructor when it
documents parameters (a ``Parameters`` section in the class or ``__init__`` docstring) and on
every public method it defines in dobsym. Run as a script to print every finding at once.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import dobsym

PKG = Path(dobsym.__file__).resolve().parent

#: numpydoc section headers (a title line underlined by dashes)
SECTIONS = {
    "Parameters", "Other Parameters", "Returns", "Yields", "Receives", "Raises", "Warns",
    "Warnings", "See Also", "Notes", "References", "Examples", "Attributes", "Methods",
}
#: the sections whose entries document parameters
PARAMETER_SECTIONS = ("Parameters", "Other Parameters")
#: an entry header of a parameter section: ``name``, ``name : type``, ``a, b : type``, ``*args``
_ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s*(?::.*)?$")
#: a citation of the issue tracker: "issue 16", "issues 13", "(#12)", "gh-8", "PR 4"
TRACKER = re.compile(
    r"\b(?:issues?|tickets?|PRs?|pull\s+requests?)\s+#?\d+"
    r"|\bgh-\d+"
    r"|(?<![&\w])#\d+\b",
    re.IGNORECASE,
)


# -- the numpydoc parser ------------------------------------------------------------------------

def sections(doc: str) -> dict[str, list[str]]:
    """The numpydoc sections of a docstring: title -> body lines (dedented as the docstring)."""
    lines = inspect.cleandoc(doc).splitlines()
    out: dict[str, list[str]] = {}
    current: list[str] | None = None
    i = 0
    while i < len(lines):
        title = lines[i].strip()
        underline = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if (title in SECTIONS and underline and set(underline) == {"-"}
                and lines[i].startswith(title)):
            current = out.setdefault(title, [])
            i += 2
            continue
        if current is not None:
            current.append(lines[i])
        i += 1
    return out


def documented_parameters(doc: str | None) -> set[str]:
    """The names documented in the ``Parameters``/``Other Parameters`` sections of ``doc``
    (``*``/``**`` prefixes stripped): the entry headers, the lines at the section's indent."""
    if not doc:
        return set()
    found = sections(doc)
    names: set[str] = set()
    for title in PARAMETER_SECTIONS:
        body = [line for line in found.get(title, []) if line.strip()]
        if not body:
            continue
        indent = min(len(line) - len(line.lstrip()) for line in body)
        for line in body:
            if len(line) - len(line.lstrip()) != indent:
                continue  # a description line
            match = _ENTRY.match(line.strip())
            if match:
                names.update(n.strip().lstrip("*") for n in match.group(1).split(","))
    return names


def has_section(doc: str | None, title: str) -> bool:
    return bool(doc) and title in sections(doc or "")


def undocumented(func: Callable, doc: str | None) -> list[str]:
    """The parameters of ``func``'s signature that ``doc`` does not document: every named
    parameter but ``self``/``cls`` must have a ``Parameters`` entry; ``*args``/``**kwargs``
    must at least be mentioned somewhere in the docstring."""
    try:
        params = inspect.signature(func).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature
        return []
    names = documented_parameters(doc)
    missing = []
    for p in params:
        if p.name in ("self", "cls") or p.name in names:
            continue
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            star = "*" if p.kind is p.VAR_POSITIONAL else "**"
            if doc and re.search(rf"(?<!\w){re.escape(p.name)}\b", doc):
                continue
            missing.append(star + p.name)
        else:
            missing.append(p.name)
    return missing


# -- what is checked ----------------------------------------------------------------------------

def _public_objects() -> list[tuple[str, object]]:
    return [(name, getattr(dobsym, name)) for name in sorted(dobsym.__all__)
            if inspect.isfunction(getattr(dobsym, name)) or inspect.isclass(getattr(dobsym, name))]


def _methods(cls: type) -> Iterator[tuple[str, Callable]]:
    """(name, function) of the public methods of ``cls`` defined in dobsym (its own or a dobsym
    base class's): plain, static and class methods; properties take no parameters."""
    for name in sorted(dir(cls)):
        if name.startswith("_"):
            continue
        raw = inspect.getattr_static(cls, name)
        func = raw.__func__ if isinstance(raw, (staticmethod, classmethod)) else raw
        if not inspect.isfunction(func):
            continue
        if not (getattr(func, "__module__", None) or "").startswith("dobsym"):
            continue
        yield name, func


def _targets() -> list[tuple[str, Callable, str | None]]:
    """(label, callable, docstring) of every signature to check."""
    out: list[tuple[str, Callable, str | None]] = []
    seen: set[int] = set()
    for name, obj in _public_objects():
        if inspect.isfunction(obj):
            out.append((name, obj, inspect.getdoc(obj)))
            continue
        assert isinstance(obj, type)
        class_doc = inspect.getdoc(obj)
        init = obj.__dict__.get("__init__")
        init_doc = init.__doc__ if inspect.isfunction(init) else None
        if has_section(class_doc, "Parameters") or has_section(init_doc, "Parameters"):
            doc = "\n\n".join(d for d in (class_doc, inspect.cleandoc(init_doc or "")) if d)
            out.append((f"{name}()", obj, doc))
        for _, func in _methods(obj):
            if id(func) in seen:
                continue  # inherited by another exported class: checked once
            seen.add(id(func))
            out.append((func.__qualname__, func, inspect.getdoc(func)))
    return out


def parameter_problems() -> dict[str, list[str]]:
    """label -> the undocumented parameters, for every checked signature that has some."""
    problems = {}
    for label, func, doc in _targets():
        missing = undocumented(func, doc)
        if missing:
            problems[label] = missing
    return problems


def see_also_problems() -> list[str]:
    """The public functions without a ``See Also`` section."""
    return [name for name, obj in _public_objects()
            if inspect.isfunction(obj) and not has_section(inspect.getdoc(obj), "See Also")]


def see_also_names(doc: str | None) -> list[str]:
    """The names a ``See Also`` section points to: the entry headers (``name : text``, or
    ``a, b``), the lines at the section's indent."""
    body = [line for line in sections(doc or "").get("See Also", []) if line.strip()]
    if not body:
        return []
    indent = min(len(line) - len(line.lstrip()) for line in body)
    names = []
    for line in body:
        if len(line) - len(line.lstrip()) == indent:
            head = line.split(" : ", 1)[0].strip().rstrip(":").strip()
            names.extend(n.strip() for n in head.split(",") if n.strip())
    return names


def see_also_unknown() -> dict[str, list[str]]:
    """Public function -> the names of its ``See Also`` that are not public dobsym names
    (a dotted name, e.g. ``numpy.linalg.solve``, points outside and is not checked)."""
    public = set(dobsym.__all__)
    out = {}
    for name, obj in _public_objects():
        if not inspect.isfunction(obj):
            continue
        bad = [n for n in see_also_names(inspect.getdoc(obj))
               if "." not in n and (n not in public or n == name)]
        if bad:
            out[name] = bad
    return out


def tracker_citations() -> list[str]:
    """``path:line: text`` of every tracker citation in the library's source files."""
    hits = []
    for path in sorted(PKG.rglob("*")):
        if "__pycache__" in path.parts or not path.is_file():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary package data
        for lineno, line in enumerate(text.splitlines(), 1):
            if TRACKER.search(line):
                hits.append(f"{path.relative_to(PKG)}:{lineno}: {line.strip()}")
    return hits


# -- the tests ----------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "label,func,doc", [pytest.param(*target, id=target[0]) for target in _targets()])
def test_every_parameter_is_documented(label, func, doc):
    missing = undocumented(func, doc)
    assert not missing, f"{label}: undocumented parameters {missing} (numpydoc 'Parameters')"


def test_every_public_function_has_see_also():
    missing = see_also_problems()
    assert not missing, f"public functions without a 'See Also' section: {missing}"


def test_see_also_points_to_public_names():
    # a misspelt or private name in See Also is a dead link in the rendered docs
    bad = see_also_unknown()
    assert not bad, f"See Also names that are not other public dobsym names: {bad}"


def test_no_tracker_citations_in_the_library():
    # the library cites the thesis (section, equation), never the issue tracker (STYLE.md)
    hits = tracker_citations()
    assert not hits, "tracker citations in dobsym/:\n" + "\n".join(hits)


def _synthetic(model, gamma, *, r=0, **options):
    """A synthetic design function, documented badly on purpose (Thm 3.3.1).

    Parameters
    ----------
    model : DisturbedModel
        The design model.
    gamma : float
        Control weight. Description lines are not entries, even when they look like one:
        r : int

    Returns
    -------
    None
    """


def test_the_checker_catches_what_it_should():
    doc = inspect.getdoc(_synthetic)
    # r (only in a description line) and **options (never mentioned) are caught
    assert documented_parameters(doc) == {"model", "gamma"}
    assert undocumented(_synthetic, doc) == ["r", "**options"]
    assert undocumented(_synthetic, None) == ["model", "gamma", "r", "**options"]
    # and pass once documented: "a, b : type" entries, a bare name, **kwargs mentioned in text
    fixed = doc.replace("\ngamma : float", "\ngamma, r : float").replace(
        "Returns", "Extra keywords are passed on as ``**options``.\n\nReturns")
    assert undocumented(_synthetic, fixed) == []
    bare = "X.\n\nParameters\n----------\nmodel\ngamma\nr\n**options\n    Passed on.\n"
    assert documented_parameters(bare) == {"model", "gamma", "r", "options"}
    # the See Also check: the synthetic has none; a section title must be underlined
    assert not has_section(doc, "See Also")
    assert has_section(doc + "\n\nSee Also\n--------\ndobc : The design.\n", "See Also")
    assert not has_section(doc + "\n\nSee Also\ndobc\n", "See Also")
    see = "X.\n\nSee Also\n--------\ndobc : The design.\n    More text : not an entry.\nESO, tune\n"
    assert see_also_names(see) == ["dobc", "ESO", "tune"]
    # the tracker regex: citations caught, ordinary words, numbers and hex colours not
    for text in ("(issue 16)", "issues 13 and 14", "see #12", "gh-8", "PR 4", "Issue #3"):
        assert TRACKER.search(text), text
    for text in ("the warning to issue (None)", "color #1f77b4", "Sec. 3.5.2", "x  # 3 items"):
        assert not TRACKER.search(text), text


if __name__ == "__main__":
    for label, missing in parameter_problems().items():
        print(f"{label}: {missing}")
    print("no See Also:", see_also_problems())
    print("See Also names not public:", see_also_unknown())
    print("\n".join(tracker_citations()))
