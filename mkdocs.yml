site_name: lt3d-fuse
site_description: Long-tailed 3D detection — detection tables, post-hoc LiDAR-RGB fusion and a fast LT3D evaluator
repo_name: lt3d-fuse
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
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
            show_source: false
            docstring_style: google
            show_root_heading: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Detection tables: tables.md
  - Python API: api.md
  - CLI reference: cli.md
  - Evaluator: evaluator.md
  - Protocol: protocol.md
  - Fusion stages: fusion.md
  - Detectors: detectors.md
  - Datasets: datasets.md
  - The LT3D study: study.md
  - The study on a cluster: cluster.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Notes:
      - The velocity head: notes/velocity.md
      - CenterNet2-lite small: notes/centernet2-lite-small.md
      - Reproducibility across machines: notes/reproducibility.md
      - "Ensembling: the IoU on val": notes/ensemble-iou.md
  - Testing: testing.md
  - Architecture: architecture.md
  - Changelog: changelog.md
