"""The docs: the API reference's docstrings (numpydoc), the config reference's currency, the README's size and
pointers, and that the docs keep what the README used to hold."""

import inspect
import re

import framework as fw
from conftest import ROOT
from framework.docs import END, START, config_reference

SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}$", re.M)


def _sections(doc: str) -> set[str]:
    return set(SECTION.findall(doc))


def _public_methods(cls):
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        function = member.fget if isinstance(member, property) else getattr(member, "__func__", member)
        function = getattr(function, "func", function)  # functools.cached_property
        if inspect.isfunction(function):
            yield name, function


def test_every_exported_function_has_a_numpydoc_docstring():
    """Each function framework exports documents its parameters and what it returns (numpydoc sections, every
    parameter named in Parameters); each exported class and each of its public methods has a docstring."""
    problems = []
    for name in fw.__all__:
        obj = getattr(fw, name)
        if inspect.isfunction(obj):
            doc = inspect.getdoc(obj) or ""
            missing = {"Parameters", "Returns"} - _sections(doc)
            params = [p for p in inspect.signature(obj).parameters if p not in ("self",)]
            unnamed = [p for p in params if not re.search(rf"^{p}\b|, {p}\b", doc, re.M)]
            if missing or unnamed:
                problems.append(f"{name}: sections {sorted(missing)} missing, parameters {unnamed} undocumented")
        elif inspect.isclass(obj):
            if not inspect.getdoc(obj):
                problems.append(f"{name}: no class docstring")
            problems += [f"{name}.{m}: no docstring" for m, f in _public_methods(obj) if not inspect.getdoc(f)]
    assert not problems, "\n".join(problems)


def test_the_check_sees_an_undocumented_parameter():
    def f(a, b):
        """Something.

        Parameters
        ----------
        a : int
            A.

        Returns
        -------
        int
        """

    doc = inspect.getdoc(f)
    assert _sections(doc) == {"Parameters", "Returns"}
    assert not re.search(r"^b\b|, b\b", doc, re.M)


def test_config_reference_is_current():
    text = (ROOT / "docs" / "config.md").read_text()
    block = text.split(START, 1)[1].split(END, 1)[0].strip()
    assert block == config_reference().strip(), "run: python -m framework.docs --write"


def test_readme_is_an_overview_that_points_into_the_docs():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    head = text.split("\n## ", 1)[0]
    assert "ffsr run studies/fig5_paper_estimate.toml" in head and "make reproduce" in head and "make test" in head
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    assert all(f"docs/{p}" in text for p in pages), [p for p in pages if f"docs/{p}" not in text]


def test_the_docs_keep_what_the_readme_held():
    """Every section heading the README had before the docs site is a heading of some docs page."""
    docs = "\n".join(p.read_text() for p in (ROOT / "docs").glob("*.md"))
    headings = {h.strip().rstrip(":") for h in re.findall(r"^#+ (.+)$", docs, re.M)}
    for old in ("Identification studies", "Identifying from logs", "Beyond least squares", "Control studies",
                "Controllers as plug-ins", "The closed loop and what the controller sees", "Before and after identification",
                "A five-minute tour", "Using the library", "Conventions: state, frames, points",
                "How the model is computed", "Reconstruction choices", "Dependencies", "What is where", "Architecture"):
        assert any(h.startswith(old) for h in headings), old
