site_name: ffsr
site_description: Closed-loop control studies of free-flying space robots
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Overview: index.md
  - Quick start: quickstart.md
  - Tutorial: tutorial.md
  - Studies: studies.md
  - Logs: logs.md
  - Conventions: conventions.md
  - Config reference: config.md
  - API reference: api.md
  - Development: development.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 3
            filters: ["!^_"]
