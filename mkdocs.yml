site_name: impc_framework
site_description: Iterative convex MPC with discrete-time high-order control barrier functions
docs_dir: docs
# Built by tests/test_docs.py with --strict: every warning (a broken link, a docstring that
# does not parse, a page missing from disk) fails the test suite.
strict: true
use_directory_urls: false
theme:
  name: material
  features: [navigation.sections, content.code.copy]
  # No web fonts: the site must render offline (the browser test runs without a network).
  font: false
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
            merge_init_into_class: true
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.tabbed:
      alternate_style: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Spec reference: spec-reference.md
  - Gallery: gallery.md
  - Generated C: generated.md
  - A changing world: changing-world.md
  - Many agents: agents.md
  - Deadlocks and the escape: deadlocks.md
  - Choices to know about: choices.md
  - Study your own system: study.md
  - Writing a solver plugin: plugins.md
  - Plugin matrix: plugin-matrix.md
  - Command line: cli.md
  - Python API: api.md
exclude_docs: |
  hooks.py
