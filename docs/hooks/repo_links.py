"""MkDocs hook (mkdocs.yml `hooks:`): links from a docs page to a repository file outside docs/.

The pages are read in two places. In the repository (any forge's file view, an editor, a checkout), a link
such as `../benchmarks/results/throughput.md` is the file itself, so the pages keep plain relative links.
In the site, which MkDocs builds from docs/ alone, MkDocs reports such a link as "not found among
documentation files" and leaves it dangling. Silencing that report (`validation: links: not_found`) would
also hide a broken link between pages, so this hook takes those links over instead, and `--strict` stays
meaningful for both kinds:

- a relative link or image whose target leaves docs/ must name an existing file of the repository (not a
  folder, nothing outside the repository); otherwise the build logs a warning naming the page, the link
  and what is wrong, which `mkdocs build --strict` turns into a failure;
- an existing target is copied into the site at `repo/<its repository path>` (a static file: Markdown is
  served as its text, a plot as an image) and the link is pointed at the copy, so the built site stands
  alone; its anchor, if any, is kept but not checked (the copy is not a rendered page).

Links between pages are left to MkDocs' own validation (mkdocs.yml sets every kind to `warn`).
"""

from __future__ import annotations

import logging
import os
import posixpath
import re
from pathlib import Path
from urllib.parse import unquote, urlsplit

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files, InclusionLevel
from mkdocs.structure.pages import Page

# Under the `mkdocs` logger, so that `--strict` counts its warnings as MkDocs' own.
log = logging.getLogger("mkdocs.hooks.repo_links")

#: Where the copies of repository files go in the site.
PREFIX = "repo"

# An inline link or image, `[text](target)` or `[text](target "title")`: group 1 is the target. The
# text may hold one level of brackets (`[`x[0]`](...)`). Reference-style definitions are not used here.
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^\s()<>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_FENCE = re.compile(r"^\s*(`{3,}|~{3,})")
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")


class RepoFile(File):
    """A repository file copied into the site as it is, even when it is Markdown (not rendered as a page)."""

    def is_documentation_page(self) -> bool:
        return False


def _blank(text: str) -> str:
    return "".join(c if c == "\n" else " " for c in text)


def outside_links(markdown: str) -> list[tuple[int, int, str]]:
    """`(start, end, target)` of every inline link or image target in `markdown`, outside code.

    Fenced code blocks and code spans are blanked out first (same length, so the offsets hold): a `[x](y)`
    there is code, not a link. A link's text may run over several lines.
    """
    masked: list[str] = []
    fence = ""
    for line in markdown.splitlines(keepends=True):
        opener = _FENCE.match(line)
        if fence:
            if opener and opener.group(1)[0] == fence[0] and len(opener.group(1)) >= len(fence):
                fence = ""
            masked.append(_blank(line))
        elif opener:
            fence = opener.group(1)
            masked.append(_blank(line))
        else:
            masked.append(_CODE_SPAN.sub(lambda m: _blank(m.group(0)), line))
    return [(m.start(1), m.end(1), m.group(1)) for m in _LINK.finditer("".join(masked))]


def resolve(target: str, page_src_uri: str, docs_dir: Path, repo_root: Path) -> tuple[str, str] | None:
    """The repository path a link leaving docs/ names, and its `#anchor` part (with the `#`, or "").

    None for a link MkDocs handles itself: an external URL, an absolute path, an anchor on the same page, a
    target inside docs/. Raises ValueError, with the reason, for a target outside the repository or not an
    existing file in it.
    """
    parts = urlsplit(target)
    if parts.scheme or parts.netloc or target.startswith(("/", "#")) or not parts.path:
        return None
    inside = posixpath.normpath(posixpath.join(posixpath.dirname(page_src_uri), unquote(parts.path)))
    if not inside.startswith("../"):
        return None
    # normpath, not resolve(): a link names a path of the repository's tree, symlinks included.
    path = Path(os.path.normpath(docs_dir / inside))
    try:
        rel = path.relative_to(os.path.normpath(repo_root)).as_posix()
    except ValueError:
        raise ValueError(f"it points outside the repository ({path})") from None
    if path.is_dir():
        raise ValueError(f"'{rel}' is a folder: link to a file in it (its README.md, say)")
    if not path.is_file():
        raise ValueError(f"'{rel}' is not a file of the repository")
    return rel, f"#{parts.fragment}" if parts.fragment else ""


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    """Point each link that leaves docs/ at the site's copy of its file; warn where there is no such file."""
    docs_dir = Path(config.docs_dir)
    repo_root = Path(config.config_file_path).parent
    src_uri = page.file.src_uri
    pieces, last = [], 0
    for start, end, target in outside_links(markdown):
        try:
            resolved = resolve(target, src_uri, docs_dir, repo_root)
        except ValueError as err:
            log.warning(f"Doc file '{src_uri}' contains a link '{target}', but {err}.")
            continue
        if resolved is None:
            continue
        rel, anchor = resolved
        copy_uri = f"{PREFIX}/{rel}"
        if files.get_file_from_path(copy_uri) is None:
            copy = RepoFile(
                copy_uri,
                src_dir=None,
                dest_dir=config.site_dir,
                use_directory_urls=config.use_directory_urls,
                inclusion=InclusionLevel.INCLUDED,
            )
            copy.abs_src_path = str(repo_root / rel)
            files.append(copy)
        # Relative to the page's source, as MkDocs expects a link to a file of the site; it then finds the
        # copy among the site's files and writes the URL the built page needs.
        pieces += [
            markdown[last:start],
            posixpath.relpath(copy_uri, posixpath.dirname(src_uri) or ".") + anchor,
        ]
        last = end
    return "".join(pieces) + markdown[last:]
