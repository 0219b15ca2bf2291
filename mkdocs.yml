site_name: gmdp
site_description: Geometric MDPs and equivariant model-based RL
docs_dir: docs
exclude_docs: |
  /hooks.py
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - docs/hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - environments/index.md
      - PointMass2D: environments/point-mass-2d.md
      - Reacher: environments/reacher.md
      - PointMass3D: environments/point-mass-3d.md
      - When the symmetry breaks: environments/broken-symmetry.md
  - The symmetry API: symmetry.md
  - Symmetry in your own agent: own-agent.md
  - Agents: agents.md
  - gmdp-bench: gmdp-bench.md
  - Results: results/README.md
  - Performance: benchmarks/speed/README.md
  - Checkpoints and trust: checkpoints.md
  - Architecture: ARCHITECTURE.md
  - API reference: api.md
  - Citing: citing.md
