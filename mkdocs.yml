site_name: vbi-jax
site_description: A differentiable simulator of railway vehicles crossing flexible bridges, in JAX, for tuning active suspensions
repo_url: ""
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - User guide: guide.md
  - Architecture: architecture.md
  - Command line: cli.md
  - Reliability: reliability.md
  - Verification: verification.md
  - Performance: performance.md
  - API reference:
      - vbi_jax (the simulator): api/vbi_jax.md
      - tuning (the tuner): api/tuning.md
      - vbi_app (the applications): api/vbi_app.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
markdown_extensions:
  - tables
  - toc:
      permalink: true
