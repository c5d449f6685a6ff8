"""The docstring examples of every dobsym module run and print what they say (the suite's
``pytest --doctest-modules dobsym``, run against the installed package)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import dobsym

MODULES = sorted(m.name for m in pkgutil.walk_packages(dobsym.__path__, prefix="dobsym."))
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=FLAGS, verbose=False, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of {name} failed"


def test_the_dobc_example_prints_the_computed_gains():
    # the dobc() docstring example shows the MAGLEV gains of Sec. 3.5.2; it must be there and
    # print what the code computes (a doctest compares the printed text)
    from dobsym.feedback import _dobc

    finder = doctest.DocTestFinder()
    tests = [t for t in finder.find(_dobc) if t.name.endswith(".dobc") and t.examples]
    assert tests, "dobc() has no Examples section"
    printed = "".join(ex.want for ex in tests[0].examples)
    assert "60.58" in printed and "591.18" in printed  # Kx of Sec. 3.5.2
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    runner.run(tests[0])
    assert runner.failures == 0


def test_help_reaches_every_public_docstring():
    # issue 12: help(dobsym.simulate) used to land on a module shadowed by the function
    import inspect
    import pydoc

    for name in dobsym.__all__:
        obj = getattr(dobsym, name)
        doc = inspect.getdoc(obj)
        assert doc, f"dobsym.{name} has no docstring"
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert doc.splitlines()[0] in pydoc.render_doc(obj, renderer=pydoc.plaintext), name
