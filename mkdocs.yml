# The docs site: `mkdocs build --strict` (CI runs it) or `mkdocs serve`; the reference pages under
# reference/ are generated at build time from the installed regbench (docs/hooks/reference.py).
site_name: regbench
site_description: Benchmarking rigid point-cloud registration on your data
docs_dir: docs
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
hooks:
  - docs/hooks/reference.py
validation:
  links:
    anchors: warn        # a link to a missing heading fails --strict
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
nav:
  - Home: index.md
  - User guide: guide.md
  - Reference:
      - Commands: reference/commands.md
      - Registrars and datasets: reference/plugins.md
      - Algorithms and metrics: algorithms.md
      - Statistics: statistics.md
      - Training: training.md
      - Data sources: data-sources.md
      - Public protocols: protocols.md
      - SfM folder layout: sfm-layout.md
      - ToF folder layout: tof-layout.md
  - Architecture: architecture.md
  - Packages: packages.md
