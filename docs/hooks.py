"""MkDocs hook: links from a page to files outside ``docs/`` (the README, ``zoo/``, ``benchmarks/out/``)
work on the repository, not on the site.  This rewrites each to the file in the repository
(``repo_url``'s tree) after checking that the file exists, so a broken link still fails the strict build.
It also writes generated tables where a page asks for them (``<!-- hardware-keys ... -->``: the table of
``HardwareConfig``'s fields).
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.exceptions import PluginError

HARDWARE_KEYS = re.compile(r"<!-- hardware-keys[^>]*-->")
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

    if HARDWARE_KEYS.search(markdown):
        from sb3_photonic_snn.pipeline.hardware_config import keys_table

        markdown = HARDWARE_KEYS.sub(lambda _: keys_table() + "\n", markdown)
    return LINK.sub(rewrite, markdown)


ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):<code>(~?)([^<]+)</code>")


def on_page_content(html: str, page, config, files) -> str:
    """The API reference's docstrings are in SB3's Sphinx style, whose roles mkdocstrings leaves raw
    (``:class:`~a.b.C```): each becomes its code name, the last part alone where the role says ``~``."""
    return ROLE.sub(
        lambda m: f"<code>{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2)}</code>", html
    )
