"""The package's structure holds: no import cycle among its modules (imports inside
functions counted), few function-local imports of its own modules, no long file or
function (scripts/structure.py measures it, as the planners' tool does)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("structure", ROOT / "scripts" / "structure.py")
structure = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(structure)
MEASURED = structure.measure(str(ROOT / "src" / "actionspace"))


def test_no_import_cycle():
    assert MEASURED["cycles"] == []


def test_at_most_15_function_local_imports_of_the_packages_own_modules():
    assert len(MEASURED["local_imports"]) <= 15, MEASURED["local_imports"]


def test_no_file_over_600_lines_and_no_function_over_80():
    assert MEASURED["long_files"] == [] and MEASURED["long_functions"] == []


def test_the_measure_finds_what_it_should(tmp_path):
    """A cycle through an import inside a function, a local import, a long file and a long
    function are each found (so the tests above can fail)."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n" + "x = 1\n" * 700)
    (pkg / "b.py").write_text("def f():\n    from . import a\n" + "    y = 1\n" * 90)
    m = structure.measure(str(pkg))
    assert m["cycles"] == [["pkg.a", "pkg.b"]] and len(m["local_imports"]) == 1
    assert [p for _, p in m["long_files"]][0].endswith("a.py")
    assert m["long_functions"][0][1].endswith("b.py:1 f")
