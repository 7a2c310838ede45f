"""MkDocs hook: links from a page to files outside ``docs/`` (the README, ``zoo/``, ``benchmarks/out/``)
work on the repository, not on the site.  This rewrites each to the file in the repository
(``repo_url``'s tree) after checking that the file exists, so a broken link still fails the strict build.
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.exceptions import PluginError

LINK = re.compile(r"\]\((?!https?://|#|mailto:)([^)\s#]+)(#[^)\s]*)?\)")


def on_page_markdown(markdown: str, page, config, files) -> str:
    docs = Path(config["docs_dir"]).resolve()
    root = docs.parent
    here = (docs / page.file.src_path).parent
    blob = config.get("repo_url", "").rstrip("/") + "/blob/main/"

    def rewrite(match: re.Match) -> str:
        target, anchor = match.group(1), match.group(2) or ""
        path = (here / target).resolve()
        if docs in path.parents or path == docs:
            return match.group(0)  # inside docs/: mkdocs checks it
        if not path.exists():
            raise PluginError(f"{page.file.src_path}: link to {target}, which does not exist")
        return f"]({blob}{path.relative_to(root).as_posix()}{anchor})"

    return LINK.sub(rewrite, markdown)
