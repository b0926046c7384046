# The hiercon_mj documentation site. Build it from the repository root:
#   mkdocs build --strict -f hiercon_mj/docs/mkdocs.yml          (into hiercon_mj/docs/site/, git-ignored)
#   mkdocs serve -f hiercon_mj/docs/mkdocs.yml                   (live preview on 127.0.0.1:8000)
# tests/test_docs_site.py builds it with --strict: a broken link, reference or snippet fails the test.
site_name: hiercon_mj
site_description: MuJoCo physics-in-the-loop testbed for contract-based hierarchical control of Elisa-3 robots
docs_dir: pages
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      # README.md sections (between `--8<-- [start:NAME]` / `[end:NAME]` markers) are included, not copied;
      # paths are relative to the repository root, where the build runs
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [../..]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            filters: ["!^_"]
            docstring_options:
              warn_missing_types: false   # types live in the signatures, not in the docstrings

nav:
  - Home: index.md
  - Commands: commands.md
  - Experiment file: experiment-file.md
  - Architecture: architecture.md
  - Contracts: contracts.md
  - Design notes: design.md
  - Findings: findings.md
  - Sim-to-real: sim-to-real.md
  - Sweeps and tuning: tuning.md
  - Contract study: contract-study.md
  - Run directory: run-directory.md
  - Lab guide: lab.md
  - Performance: performance.md
  - Figure gallery: gallery.md
  - API reference:
      - api/index.md
      - api/config.md
      - api/layers.md
      - api/drivers.md
      - api/runtime.md
      - api/studies.md
      - api/notebook.md
  - Development: development.md
  - Changelog: changelog.md
