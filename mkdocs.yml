site_name: fourierpc
site_description: Fourier features for point-cloud imitation learning
repo_name: fourierpc
strict: true
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo
plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
      ignore_h1_titles: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Architecture: architecture.md
  - User guide:
      - Fourier features: guide/fourier-features.md
      - Point-cloud preprocessing: guide/preprocessing.md
      - Encoders: guide/encoders.md
      - Policy: guide/policy.md
      - Deploy on a robot: guide/deploy.md
      - Data: guide/data.md
      - Bring your own data: guide/byod.md
      - Built-in precision task: guide/precision-task.md
      - Policies that learn: guide/learning.md
      - Simulation and rollouts: guide/simulation.md
      - Analysis and reports: guide/analysis.md
      - Performance: guide/performance.md
      - Reliability and safety: guide/reliability.md
  - Tutorials:
      - Spectral bias in 1D: tutorials/01_spectral_bias_1d.ipynb
      - Fourier features in 3D: tutorials/02_fourier_features_3d.ipynb
      - The graph spectrum: tutorials/03_graph_spectrum.ipynb
      - A full policy: tutorials/04_full_policy.ipynb
      - Bring your own encoder: tutorials/05_bring_your_own_encoder.ipynb
      - Benchmarks (ManiSkill3, RoboCasa, real robot): tutorials/06_benchmarks.ipynb
  - Benchmarks: benchmarks.md
  - Reproducing the paper: reproducing.md
  - Experiments log:
      - "The learning-curve study (runs A-AO)": experiments/log.md
      - "ManiSkill3 on a laptop": experiments/maniskill.md
  - Reference:
      - CLI: reference/cli.md
      - Configs: reference/configs.md
  - API:
      - fourierpc: api/fourierpc.md
      - fourierpc.frames: api/frames.md
      - fourierpc.features: api/features.md
      - fourierpc.geometry: api/geometry.md
      - fourierpc.transforms: api/transforms.md
      - fourierpc.encoders: api/encoders.md
      - fourierpc.diffusion: api/diffusion.md
      - fourierpc.goals: api/goals.md
      - fourierpc.policy: api/policy.md
      - fourierpc.data: api/data.md
      - fourierpc.integrations: api/integrations.md
      - fourierpc.sim: api/sim.md
      - fourierpc.callbacks: api/callbacks.md
      - fourierpc.analysis: api/analysis.md
      - fourierpc.cli: api/cli.md
