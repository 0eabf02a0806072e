site_name: sosrl
site_description: Barrier-certified safe reinforcement learning with sum-of-squares and QP control-barrier filters
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  *.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo

nav:
  - Getting started: index.md
  - What is certified: guarantees.md
  - The method: method.md
  - Systems:
      - Pendulum: systems/pendulum.md
      - Cart-pole: systems/cartpole.md
      - Car-following: systems/car-following.md
  - Your own system: own-system.md
  - Configuration: configuration.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
  - API reference:
      - Overview: api/index.md
      - Shared utilities: api/utilities.md
      - Systems and envs: api/systems.md
      - Models: api/models.md
      - SOS programs: api/sos.md
      - Barriers: api/barriers.md
      - Filters: api/filters.md
      - Safety layer and agents: api/layer.md
      - Experiments: api/experiments.md
      - Plots: api/plots.md
      - Command line: api/cli.md

# docs/hooks.py writes configuration.md from the config dataclasses at build time and checks that every module
# of the package is on an API page
hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.details

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/griffe_doctest.py
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            filters: ["!^_"]
            separate_signature: true
            show_signature_annotations: true
