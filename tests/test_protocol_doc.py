"""Every protocol code the project cites resolves to docs/protocol.md, and nothing cites the
tracker: the repository stands on its own."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "protocol.md").read_text()


def _cited_in() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").rglob("*.md"))]
    for ext in ("py", "toml"):
        files += sorted((ROOT / "src").rglob(f"*.{ext}"))
    files += sorted((ROOT / "benchmarks").glob("*.py"))
    return [f for f in files if f.name != "protocol.md"]


TEXT = {f: f.read_text() for f in _cited_in()}
SECTION = re.compile(r"PROTOCOL(?: section)? (\d+[A-Z]?(?:\.\d+)?)")
QUIRK = re.compile(r"(?<![\w.])([QD]\d{1,2})(?![\w.])")
SECTIONS = set(re.findall(r"^##+ (\d+[A-Z]?(?:\.\d+)?)\.? ", DOC, flags=re.M))
# a LaTeX label of the paper; matplotlib's colours ("tab:blue") are not
LABEL = re.compile(r"(?<![\w`])((?:eq|alg|sec|fig|tab(?!:(?:blue|orange|green|red|purple|"
                   r"brown|pink|gray|grey|olive|cyan)\b)):[A-Za-z_-]+)")
LABELS = set(re.findall(r"^\| `((?:eq|alg|sec|tab|fig):[A-Za-z_-]+)` \|", DOC, flags=re.M))
QUIRKS = set(re.findall(r"^- \*\*(Q\d+) ", DOC, flags=re.M)) | set(
    re.findall(r"^\| (D\d+) \|", DOC, flags=re.M))


def _cites(pattern) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for f, text in TEXT.items():
        for code in pattern.findall(text):
            out.setdefault(code, set()).add(str(f.relative_to(ROOT)))
    return out


def test_the_doc_has_its_sections_and_entries():
    assert {"0.1", "1.4", "2.9", "3", "5A.6", "7", "9"} <= SECTIONS
    assert {f"Q{i}" for i in range(1, 31)} <= QUIRKS
    assert {f"D{i}" for i in range(1, 22)} <= QUIRKS


@pytest.mark.parametrize("code,where", sorted(_cites(SECTION).items()))
def test_every_cited_section_exists(code, where):
    assert code in SECTIONS, f"PROTOCOL {code}, cited in {sorted(where)}, is not a section " \
                             "of docs/protocol.md"


@pytest.mark.parametrize("code,where", sorted(_cites(QUIRK).items()))
def test_every_cited_quirk_exists(code, where):
    assert code in QUIRKS, f"{code}, cited in {sorted(where)}, has no entry in docs/protocol.md"


def test_every_update_rule_names_its_label():
    """The estimators cite the paper's label of the rule each implements."""
    for name in ("full.py", "online.py", "action.py", "parameter.py", "episodic.py"):
        text = (ROOT / "src" / "actionspace" / "estimators" / name).read_text()
        assert LABEL.search(text), f"estimators/{name} cites no label of the paper"


@pytest.mark.parametrize("label,where", sorted(_cites(LABEL).items()))
def test_every_cited_label_is_explained(label, where):
    assert label in LABELS, f"{label}, cited in {sorted(where)}, is not in section 10 of " \
                            "docs/protocol.md"


def test_nothing_cites_the_tracker_or_an_outside_protocol_file():
    for f, text in TEXT.items():
        assert not re.search(r"\bissue \d+|the \w+ issue\b", text), f
        assert "PROTOCOL.md" not in text, f


def test_every_markdown_file_named_is_in_the_repository():
    """A project document named in upper case (README.md, BENCHMARKS.md) in a docstring or
    a document is one we ship (lower-case names such as tuning.md are outputs)."""
    shipped = {p.name for p in [*ROOT.glob("*.md"), *(ROOT / "docs").rglob("*.md")]}
    missing = {(name, str(f.relative_to(ROOT))) for f, text in TEXT.items()
               for name in re.findall(r"\b([A-Z][A-Z_-]*\.md)\b", text)
               if name not in shipped}
    assert not missing, sorted(missing)


def _quirk_bullets() -> dict[str, list[str]]:
    """Section 9's bullets (each joined to one line), by experiment."""
    sec = DOC[DOC.index("## 9. "):DOC.index("## 10. ")]
    names = {"MNIST": "mnist", "Linear regression": "linreg", "LQG": "lqr"}
    out: dict[str, list[str]] = {}
    for part in re.split(r"^### ", sec, flags=re.M)[1:]:
        title, _, body = part.partition("\n")
        if title.strip() in names:
            out[names[title.strip()]] = [" ".join(b.split()) for b in
                                         re.split(r"^- ", body, flags=re.M)[1:]]
    return out


def test_every_measured_quirk_effect_the_doc_quotes_is_the_stored_reports():
    """A section-9 bullet that names a field of docs/paper/protocol_effects.csv quotes
    that row's effect and interval as the report writes them (a rerun of the report
    that moves a number fails here until the doc says the new one)."""
    import pandas as pd

    from actionspace.effects import effect_text

    bullets = _quirk_bullets()
    assert set(bullets) == {"mnist", "linreg", "lqr"}
    checked = 0
    for r in pd.read_csv(ROOT / "docs" / "paper" / "protocol_effects.csv").itertuples():
        named = [b for b in bullets[r.experiment]
                 if f"`protocol.{r.field}`" in b or f"`{r.field}`" in b]
        for b in named:
            assert effect_text(r) in b, (r.experiment, r.field, effect_text(r), b[:120])
            checked += 1
    assert checked >= 12
