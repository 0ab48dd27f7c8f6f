"""mkdocs hook (mkdocs.yml ``hooks``): the README is the site's home page.

The README links the pages as ``docs/<page>.md``; as the site's ``index.md`` at the root of
docs/ those links lose the ``docs/`` prefix, and its links to files beside docs/
(CHANGELOG.md) go one level up, as in the pages themselves.
"""
from __future__ import annotations

import re
from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]


def home_page(readme: str) -> str:
    """The README's text with its links made relative to docs/."""
    text = re.sub(r"\]\((?!https?:|#)([^)/]+\.md)\)", r"](../\1)", readme)   # CHANGELOG.md
    return text.replace("](docs/", "](")


def on_files(files: Files, config: MkDocsConfig) -> Files:
    files.append(File.generated(config, "index.md",
                                content=home_page((ROOT / "README.md").read_text("utf-8"))))
    return files
