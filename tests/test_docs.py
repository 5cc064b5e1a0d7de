"""The documentation builds and holds together: the API reference generated from the
docstrings (pdoc), the relative links of the README and the docs pages, and the references
to the docs from the package's own text."""

import re
import warnings
from pathlib import Path

import pytest

from lqgobs_drake.analysis.figures import QUOTING_FILES

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(["README.md", "CHANGELOG.md", *(f"docs/{p.name}" for p in ROOT.glob("docs/*.md"))])
#: A Markdown link or image: group 1 the target, without its title.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _relative_targets(text: str) -> list[str]:
    """The link targets of a Markdown ``text`` that point into the repository: not web
    addresses, mail or in-page anchors; outside fenced code blocks."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    targets = [m.group(1) for m in LINK.finditer(text)]
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def _anchors(text: str) -> set[str]:
    """GitHub's anchors of the headings of a Markdown ``text``."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    out = set()
    for heading in re.findall(r"^#+ (.+)$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


@pytest.mark.parametrize("rel", PAGES)
def test_every_relative_link_resolves(rel):
    text = (ROOT / rel).read_text()
    broken = []
    for target in _relative_targets(text):
        path, _, anchor = target.partition("#")
        file = (ROOT / rel).parent / path
        if not file.exists():
            broken.append(target)
        elif anchor and file.suffix == ".md" and anchor not in _anchors(file.read_text()):
            broken.append(target)
    assert not broken, f"{rel}: links to nothing: {broken}"


def test_the_link_check_sees_a_broken_link(tmp_path):
    # The checker's own parts on a page with one good and two broken links.
    text = "[a](docs/method.md) [b](docs/nope.md) ![c](x.png) [web](https://drake.mit.edu)\n"
    text += "```text\n[in code](ignored.md)\n```\n"
    assert _relative_targets(text) == ["docs/method.md", "docs/nope.md", "x.png"]
    assert "1-the-problem-and-the-closed-loop" in _anchors((ROOT / "docs/method.md").read_text())


def test_every_docs_page_is_checked_for_figures():
    # A page of docs/ that could quote a figure without the figure test seeing it.
    assert set(PAGES) == set(QUOTING_FILES)


def test_the_package_points_only_to_pages_that_exist():
    # Docstrings and messages cite docs pages by path; a moved or renamed page breaks them.
    missing = set()
    for source in (ROOT / "lqgobs_drake").rglob("*.py"):
        for page in re.findall(r"docs/([a-z0-9_-]+\.md)", source.read_text()):
            if not (ROOT / "docs" / page).exists():
                missing.add(f"{source.relative_to(ROOT)}: docs/{page}")
    assert not missing, sorted(missing)


def _public_modules() -> list[str]:
    """The package and its public modules and subpackages, one level down (pdoc walks the
    subpackages itself; the package's ``__all__`` would hide its modules from it)."""
    import pkgutil

    import lqgobs_drake

    names = [m.name for m in pkgutil.iter_modules(lqgobs_drake.__path__, "lqgobs_drake.")]
    return ["lqgobs_drake", *(n for n in names if not n.rsplit(".", 1)[1].startswith("_"))]


def test_the_api_reference_builds(tmp_path):
    pdoc = pytest.importorskip("pdoc")
    with warnings.catch_warnings():
        # pdoc warns when a module fails to import or a docstring cannot be rendered: a
        # broken reference fails the build.
        warnings.simplefilter("error")
        pdoc.pdoc(*_public_modules(), output_directory=tmp_path)
    pages = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.html")}
    for page in (
        "lqgobs_drake.html",
        "lqgobs_drake/controller.html",
        "lqgobs_drake/core/obstacle/obstacle.html",
        "lqgobs_drake/scenario.html",
        "lqgobs_drake/analysis/figures.html",
    ):
        assert page in pages, page
    top = (tmp_path / "lqgobs_drake.html").read_text()
    for name in ("LQGObstacle", "PlanarRobot", "load_scenario", "add_lqg_obstacle_controller"):
        assert name in top, name
    obstacle = (tmp_path / "lqgobs_drake/core/obstacle/obstacle.html").read_text()
    assert "contains" in obstacle


def test_the_cli_page_names_every_subcommand_and_flag():
    import argparse

    from lqgobs_drake.cli import build_parser

    page = (ROOT / "docs" / "cli.md").read_text()
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    missing = []
    for name, command in sub.choices.items():
        if f"## lqgobs {name}" not in page:
            missing.append(name)
        for action in command._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help") and f"`{flag}" not in page:
                    missing.append(f"{name} {flag}")
    assert not missing, missing
