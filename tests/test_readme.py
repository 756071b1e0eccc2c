"""The README's Python works as written: every ``actionspace.X.Y`` it names resolves after a
plain ``import actionspace``, every ``from actionspace... import`` imports, and the
blocks that are cheap to run are run."""

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)
NAMES = sorted(set(re.findall(r"(?<![\w/.-])actionspace(?:\.[A-Za-z_]\w*)+", README)))


def test_the_readme_has_python_to_check():
    assert BLOCKS and len(NAMES) >= 5


@pytest.mark.parametrize("name", NAMES)
def test_every_named_attribute_resolves(name):
    import actionspace

    obj = actionspace
    for part in name.split(".")[1:]:
        obj = getattr(obj, part)  # AttributeError names what the README got wrong


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_every_block_parses_and_its_imports_work(i):
    tree = ast.parse(BLOCKS[i])
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                importlib.import_module(alias.name)
        elif isinstance(node, ast.ImportFrom) and node.module:
            mod = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(mod, alias.name) or importlib.import_module(
                    f"{node.module}.{alias.name}")


def test_the_gymnasium_block_runs():
    (block,) = [b for b in BLOCKS if "gym.make" in b]
    exec(compile(block, "README.md", "exec"), {})


@pytest.mark.parametrize("doc", ["README.md", "docs/results.md", "docs/protocol.md"])
def test_every_linked_file_exists(doc):
    path = ROOT / doc
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text()):
        if "://" not in target:
            assert (path.parent / target).exists(), f"{doc} links to missing {target}"
