site_name: spmhd-jax
site_description: Differentiable smoothed particle magnetohydrodynamics in JAX
docs_dir: docs
site_dir: site

theme:
  name: material
  features:
    - navigation.sections
    - toc.follow
    - content.code.copy

nav:
  - Home: index.md
  - User guide:
      - Setups: setups.md
      - Command line: cli.md
      - Gradients: gradients.md
      - Ensembles: ensembles.md
      - Cores, GPUs and machines: devices.md
      - Runs that survive faults: faults.md
      - File formats: formats.md
  - Method:
      - The discrete equations: equations.md
      - Conventions: conventions.md
      - Options: options.md
  - Results:
      - Validation: validation.md
      - Stability: stability.md
      - Performance: performance.md
  - Notebooks:
      - Sod shock tube: notebooks/sod_shock_tube.ipynb
      - Divergence advection: notebooks/divergence_advection.ipynb
      - Brio-Wu shock tube: notebooks/brio_wu.ipynb
      - Isolated wave: notebooks/isolated_wave.ipynb
      - Orszag-Tang vortex: notebooks/orszag_tang.ipynb
      - Gradient study: notebooks/gradient_study.ipynb
      - Ensemble: notebooks/ensemble.ipynb
  - Developers:
      - Architecture: architecture.md
      - API reference: api.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
