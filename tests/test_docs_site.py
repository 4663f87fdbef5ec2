"""The documentation site (mkdocs.yml, docs/) builds strictly, and a strict build fails on every kind of
broken reference: a link to a missing page or anchor, a link to a repository file that is not there (the
hook docs/hooks/repo_links.py checks those), a page left out of the nav, a nav entry without its page.

The README is the landing page: short, and its two commands are the ones docs/getting-started.md explains.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import REPO

needs_mkdocs = pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None, reason="mkdocs is installed by the dev extra"
)


def _hook() -> ModuleType:
    spec = importlib.util.spec_from_file_location("repo_links", REPO / "docs" / "hooks" / "repo_links.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    """`mkdocs build --strict`, as .ci/run runs it, of the site `config` describes."""
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)]
    env = {"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)


def _code_blocks(text: str, lang: str = "sh") -> list[str]:
    return [block.split("\n```", 1)[0] for block in text.split(f"```{lang}\n")[1:]]


def test_the_readme_is_a_landing_page_of_at_most_150_lines() -> None:
    lines = (REPO / "README.md").read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines; the reference belongs in docs/"


def test_getting_started_explains_the_readmes_two_commands() -> None:
    readme = _code_blocks((REPO / "README.md").read_text())
    guide = _code_blocks((REPO / "docs" / "getting-started.md").read_text())
    assert len(readme) == 2 and guide == readme


def _slug(heading: str) -> str:
    """A heading's anchor as GitHub and MkDocs both write it for the plain headings used here."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@needs_mkdocs
def test_the_readmes_links_name_files_and_headings_of_the_repository() -> None:
    """The README is read outside the site (a forge, a checkout), so mkdocs does not check it: this does."""
    readme = (REPO / "README.md").read_text()
    targets = [target for _, _, target in _hook().outside_links(readme)]
    assert "docs/getting-started.md" in targets  # the finder does find the README's links
    for target in targets:
        if "://" in target:
            continue
        path, _, anchor = target.partition("#")
        assert (REPO / path).exists(), f"README.md links to {target}, which is not in the repository"
        if anchor:
            headings = [
                line.lstrip("#") for line in (REPO / path).read_text().splitlines() if line[:1] == "#"
            ]
            assert anchor in {_slug(h) for h in headings}, f"README.md links to {target}: no such heading"


@needs_mkdocs
def test_links_in_code_are_not_links() -> None:
    text = (
        "See [the results](../benchmarks/results/x.md) and `[not](../a.md)`.\n"
        "```python\nx = [a](../b.md)\n```\n"
        '![a plot over\ntwo lines](../leaderboard/p.png "title")\n'
    )
    found = [target for _, _, target in _hook().outside_links(text)]
    assert found == ["../benchmarks/results/x.md", "../leaderboard/p.png"]


@needs_mkdocs
def test_a_link_out_of_docs_resolves_to_a_repository_file_or_says_why_not(tmp_path: Path) -> None:
    hook = _hook()
    docs = tmp_path / "docs"
    (docs / "api").mkdir(parents=True)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "x.md").write_text("# x\n")
    assert hook.resolve("../results/x.md#a-b", "page.md", docs, tmp_path) == ("results/x.md", "#a-b")
    assert hook.resolve("../../results/x.md", "api/page.md", docs, tmp_path) == ("results/x.md", "")
    for mkdocs_own in ("other.md", "api/other.md#x", "#here", "https://example.org/x.md", "/abs.md"):
        assert hook.resolve(mkdocs_own, "page.md", docs, tmp_path) is None
    for target, why in [
        ("../results/y.md", "'results/y.md' is not a file of the repository"),
        ("../results/", "'results' is a folder"),
        ("../../elsewhere.md", "outside the repository"),
    ]:
        with pytest.raises(ValueError, match=why):
            hook.resolve(target, "page.md", docs, tmp_path)


@needs_mkdocs
@pytest.mark.slow
def test_the_site_builds_strictly_with_its_repository_files(tmp_path: Path) -> None:
    proc = _build(REPO / "mkdocs.yml", tmp_path / "site")
    assert proc.returncode == 0, proc.stderr
    # A link out of docs/ points at the site's copy of the file, which is there.
    board = (tmp_path / "site" / "boards" / "index.html").read_text()
    assert 'href="../repo/leaderboard/README.md"' in board
    assert (tmp_path / "site" / "repo" / "leaderboard" / "README.md").read_text() == (
        REPO / "leaderboard" / "README.md"
    ).read_text()
    # The API pages are generated from the docstrings.
    assert "td_target" in (tmp_path / "site" / "api" / "targets" / "index.html").read_text()
    assert not (tmp_path / "site" / "hooks").exists()  # the build's hook is no page of the site


@needs_mkdocs
@pytest.mark.slow
def test_every_broken_reference_fails_the_strict_build(tmp_path: Path) -> None:
    """A copy of the site with one fault of each kind: every one is reported, and the build fails."""
    repo = tmp_path / "repo"
    shutil.copytree(REPO / "docs", repo / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for linked in ("benchmarks", "leaderboard", "examples"):  # what the pages link to out of docs/
        (repo / linked).symlink_to(REPO / linked)
    config = (REPO / "mkdocs.yml").read_text()
    assert "  - Speed: speed.md\n" in config
    config = config.replace("  - Speed: speed.md\n", "  - Ghost: ghost.md\n")  # speed.md left out, too
    (repo / "mkdocs.yml").write_text(config)
    faults = {
        "no-such-page.md": "'no-such-page.md', but the target is not found among documentation files",
        "runs.md#no-such-anchor": "does not contain an anchor '#no-such-anchor'",
        "../benchmarks/results/no-such-result.md": "is not a file of the repository",
        "../leaderboard/": "'leaderboard' is a folder",
    }
    page = repo / "docs" / "agents.md"
    page.write_text(page.read_text() + "".join(f"\n[fault]({target})\n" for target in faults))
    proc = _build(repo / "mkdocs.yml", tmp_path / "site")
    assert proc.returncode != 0
    for target, message in faults.items():
        assert f"'{target}'" in proc.stderr and message in proc.stderr, (target, proc.stderr)
    assert "'ghost.md'" in proc.stderr  # a nav entry without its page
    assert 'not included in the "nav" configuration:\n  - speed.md\n' in proc.stderr  # a page not in it
    assert "warnings in strict mode!" in proc.stdout + proc.stderr
