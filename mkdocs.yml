# API reference and topic pages of torch-hri, built from the docstrings: bash scripts/docs.sh [SITE_DIR]
site_name: torch-hri
site_description: Safe, adaptive physical human-robot interaction control in PyTorch
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3

# --strict fails on a link to a missing page or image inside docs/ and on a page missing from the nav;
# links to files outside docs/ (../README.md; there are none at present) and absolute links only
# log at INFO. (The nested form works with mkdocs 1.5 and 1.6.)
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: info
  links:
    not_found: warn
    absolute_links: info
    unrecognized_links: info

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # our docstrings are free-form with Google-style "Args:"/"Returns:"/"Raises:" sections:
            # several names may share an entry ("K, D: ..."), signatures are often unannotated, and a
            # Returns block is prose about one (possibly tuple) value
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
              returns_multiple_items: false
            show_source: false
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_root_toc_entry: true
            heading_level: 2
            show_symbol_type_heading: true
            show_if_no_docstring: false
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_[^_]"]

nav:
  - Home: index.md
  - Start here:
      - Install and run: install.md
      - Architecture: architecture.md
      - Your own controller: extending.md
      - Results: results.md
      - Benchmarks: benchmarks.md
      - Testing: testing.md
  - Topics:
      - Outer loop (OPFB): outer_loop.md
      - Inner loop (ABLF + RBFNN): inner_loop.md
      - The Panda in MuJoCo: panda.md
      - Sensing and libfranka's command path: sensing.md
      - Any serial arm: robots.md
      - The double-loop pHRI demo: hri_demo.md
      - The demo's engines (eager, compiled): engine.md
      - A person in the loop (--viewer): viewer.md
      - Learned dynamics that generalise: generalization.md
      - Reading the seed paper: paper_notes.md
      - Panda facts: panda_facts.md
      - UR5e facts: ur5e_facts.md
      - Failure behaviour: failure_behaviour.md
      - Scale out (shards, Ray, sweeps): scale_out.md
      - Deployment (TorchScript, torch.export, C++): deploy.md
  - API:
      - torch_hri (top-level modules): api/torch_hri.md
      - torch_hri.outer: api/outer.md
      - torch_hri.inner: api/inner.md
      - torch_hri.robots: api/robots.md
      - torch_hri.sim: api/sim.md
      - torch_hri.hri: api/hri.md
      - torch_hri.tasks: api/tasks.md
      - torch_hri.learning: api/learning.md
      - torch_hri.experiments: api/experiments.md
      - torch_hri.deploy: api/deploy.md
