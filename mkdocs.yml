# The documentation site: `mkdocs serve` to read it, `mkdocs build --strict` in .ci/run.
site_name: cpsmc
site_description: Reproducible sliding-mode control experiments on a cart-pole, simulated or over CAN
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - cpsmc/tools/docsite.py   # the configuration reference and the layers, generated at build
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 3
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Tutorials:
      - Reproduce the paper's tables: tutorials/reproduce.md
      - Add a controller: controllers.md
      - Drive a cart over CAN: tutorials/cart.md
      - A policy in the Gymnasium environment: tutorials/gym.md
  - How-to:
      - Sweeps on a cluster, Monte Carlo: howto/cluster.md
      - The results store: howto/store.md
      - Foxglove, recorded or live: howto/foxglove.md
      - Write a cart backend: backend.md
  - Explanations:
      - The paper and what it gets wrong: paper.md
      - Studies beyond the tables: studies.md
      - Reliability: reliability.md
      - Architecture: architecture.md
  - Reference:
      - Configuration: reference/configuration.md
      - Python API: reference/api.md
      - The CAN protocol: can.md
