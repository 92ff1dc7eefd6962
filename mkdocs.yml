# The docs site: pip install -e ".[docs]" && mkdocs build --strict (writes site/; mkdocs serve to preview).
# Everything builds offline: no remote fonts, inventories or scripts.
site_name: hocbf
site_description: High-order and differentiable control barrier functions from one symbolic definition
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _griffe/

theme:
  name: material
  font: false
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
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/_griffe/shape_sections.py:ShapeSections
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - User guide:
      - Define a system: guide/system.md
      - HOCBF rows: guide/rows.md
      - Safety filters and layers: guide/filter.md
      - Feasibility: guide/feasibility.md
      - Verification: guide/verification.md
      - "Verification: method and soundness": verification.md
      - Robust and sampled-data rows: robust_rows.md
      - Perception: guide/perception.md
      - The vehicle study: guide/vehicle.md
      - Gymnasium: guide/gym.md
      - Deploying without Python: export.md
      - Feature breadth (vs CBFKit, cbfpy): features.md
  - API reference:
      - hocbf: api/hocbf.md
      - hocbf.qp: api/qp.md
      - hocbf.nn: api/nn.md
      - hocbf.gym: api/gym.md
      - feasibility: api/feasibility.md
      - perception: api/perception.md
  - Results:
      - Overview: results/README.md
      - Vehicle, ground truth: results/vehicle/RESULTS_SIM.md
      - Vehicle, vision policy: results/vehicle/vision/RESULTS.md
      - Vehicle, vision policy (previous policies): results/vehicle/vision/RESULTS_HOLD.md
      - Vehicle, estimate bias: results/vehicle/vision/ESTIMATE_BIAS.md
      - Vehicle, estimator: results/vehicle/RESULTS_ESTIMATOR.md
      - Vehicle, estimator (the policies' encoder): results/vehicle/RESULTS_ESTIMATOR_ENCODER.md
      - Vehicle, estimator (clean data): results/vehicle/RESULTS_ESTIMATOR_CLEAN.md
      - Feasibility: results/feasibility/RESULTS.md
      - Adaptive class-K gains: results/feasibility/ADAPTIVE_RESULTS.md
      - Sound verification: results/feasibility/CERTIFY_RESULTS.md
      - Constraint evaluation: results/benchmarks/CONSTRAINT_EVAL_RESULTS.md
      - QP layer: results/benchmarks/QP_LAYER_RESULTS.md
      - Safety filter: results/benchmarks/SAFETY_FILTER_RESULTS.md
      - NMPC: results/benchmarks/NMPC_RESULTS.md
      - Rendering: results/benchmarks/RENDER_RESULTS.md
      - Robust rows: results/benchmarks/ROBUST_ROWS_RESULTS.md
      - QP stress: results/benchmarks/STRESS_QP_RESULTS.md
      - QP stress, fast paths: results/benchmarks/STRESS_QP_FAST_RESULTS.md
      - Filter exported to C: results/benchmarks/EXPORT_C_RESULTS.md
  - Changelog: changelog.md
