site_name: gridswarm
site_description: Distributed pinning-based secondary control of an islanded microgrid, one process per DG over Zenoh
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  gen_reference.py
  griffe_doctests.py
theme:
  name: material
  features: [navigation.sections, content.code.copy]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
plugins:
  - search
  - gen-files:
      scripts: [docs/gen_reference.py]
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            extensions: [docs/griffe_doctests.py:FenceDoctests]
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Installing: install.md
  - Scenarios, systems and studies: scenarios.md
  - The swarm: swarm.md
  - A lab of edge devices: lab.md
  - Recordings and viewers: recordings.md
  - Analysis: analysis.md
  - What the studies answer: answers.md
  - Where we differ from the paper: paper.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
  - Layout: layout.md
  - Generated tables: figures/tables.md
  - Command line: cli.md
  - API reference: reference/
