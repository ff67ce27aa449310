# The documentation site: the guides of docs/ and an API reference rendered from the
# docstrings and python/mako_rs/_core.pyi (mkdocstrings reads the source statically; the
# extension need not be built). `make docs` builds it with --strict, as the test command does.
site_name: mako
site_description: Meta-adaptive Koopman operators for learning-based adaptive MPC, with a Rust engine
docs_dir: docs
site_dir: site
strict: true
# A link to a heading or a figure's anchor that does not exist fails the strict build too.
validation:
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

exclude_docs: |
  griffe_roles.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [python]
          options:
            docstring_style: google
            extensions:
              - docs/griffe_roles.py
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_if_no_docstring: false
            heading_level: 2

nav:
  - Home: index.md
  - Use it:
      - Install: install.md
      - Get started: getting_started.md
      - Your own system: own_system.md
      - When adaptation hurts: adaptation.md
      - Scenarios: scenarios.md
      - Limits and measurements: constraints.md
      - Baselines: baselines.md
      - Sweeps:
          - sweeps.md
          - The eps x alpha sweep: sweeps/eps_alpha/report.md
          - Its tables: sweeps/eps_alpha/tables.md
      - Performance: performance.md
  - Results:
      - results.md
      - Numbers: numbers.md
      - Cartpole: results/cartpole/report.md
      - GRN: results/grn/report.md
      - Reactor-separator: results/reactor_separator/report.md
  - Studies:
      - Adaptation on any plant: studies/adaptation_any_plant.md
      - The guard: studies/guard.md
      - Encoder L2: studies/l2.md
      - The robust law: studies/robust_law.md
      - The adaptation law (least squares): studies/adaptation_law.md
  - Reference:
      - Specification: spec.md
      - Glossary: glossary.md
      - Model format: model_format.md
      - Dataset format: dataset_format.md
      - Code layout: layout.md
      - Architecture: architecture.md
  - API reference:
      - reference/index.md
      - Plants and systems: reference/plants.md
      - Models: reference/models.md
      - Control: reference/control.md
      - Closed loop: reference/closed_loop.md
      - Datasets: reference/datasets.md
      - Tuning: reference/tuning.md
      - Sweeps: reference/sweeps.md
      - Exceptions: reference/exceptions.md
      - More modules: reference/modules.md
