site_name: jaxrod
site_description: Differentiable simulation of growing elastic rods in JAX
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.suggest
    - search.highlight
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - "Chapter 2: buckling on a foundation": tutorials/chapter2.md
      - "Chapter 3: morphogenesis": tutorials/chapter3.md
      - "Chapter 4: the straight crypt": tutorials/chapter4.md
      - Inverse problems: tutorials/inverse.md
  - Reproducing the thesis: gallery/index.md
  - Notebooks:
      - "01 Linear stability": notebooks/01_linear_stability.ipynb
      - "02 Post-buckling": notebooks/02_post_buckling.ipynb
      - "03 Morphogenesis": notebooks/03_morphogenesis.ipynb
      - "04 Growth and homeostasis": notebooks/04_growth_homeostasis.ipynb
      - "05 Inverse problems": notebooks/05_inverse.ipynb
      - "06 Crypt: self-contact": notebooks/06_crypt.ipynb
  - API reference:
      - api/index.md
      - "BVP engine": api/bvp.md
      - "Continuation and evolution": api/evolution.md
      - "Chapter 2: buckling": api/buckling.md
      - "Chapter 3: morphogenesis": api/morphogenesis.md
      - "Chapter 4: straight rod": api/straight.md
      - "Inverse problems": api/inverse.md
      - "Profiles, geometry, plots": api/misc.md
      - "jaxrod.internal": api/internal.md
  - CLI reference: cli.md

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
      ignore_h1_titles: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_root_heading: true
            show_root_full_path: true
            show_root_toc_entry: true
            show_source: false
            show_bases: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_", "^__init__$", "^__call__$"]
            merge_init_into_class: true
            heading_level: 2
            show_symbol_type_heading: true
            show_symbol_type_toc: true

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true

exclude_docs: |
  hooks.py
  gallery/make_gallery.py
  gallery/generated/
