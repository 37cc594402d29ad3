"""MkDocs hook: adds the generated reference pages (regbench/cli/reference.py) to the site at build time."""

from __future__ import annotations

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files


def on_files(files: Files, config: MkDocsConfig) -> Files:
    from regbench.cli.reference import reference_pages

    for path, markdown in reference_pages().items():
        files.append(File.generated(config, path, content=markdown))
    return files
