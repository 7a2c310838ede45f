site_name: sb3_photonic_snn
site_description: Stable-Baselines3 extension for photonic spiking reinforcement learning
docs_dir: docs
site_dir: site
strict: true
repo_url: https://github.com/sb3-photonic-snn/sb3_photonic_snn
hooks: [docs/hooks.py]
exclude_docs: |
  hooks.py
theme:
  name: material
  features: [navigation.sections, content.code.copy]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 2
nav:
  - Home: README.md
  - Getting started: getting-started.md
  - Glossary: glossary.md
  - How-tos: howto.md
  - Design: design.md
  - Code layout: architecture.md
  - Command line: cli.md
  - Calibration: calibration.md
  - Hardware API: hardware-api.md
  - Serving a lab's chip: deployment.md
  - Pipeline from Python: pipeline.md
  - Sweeps: sweeps.md
  - Benchmarks:
      - benchmarks/README.md
      - benchmarks/learn.md
      - benchmarks/suite.md
      - benchmarks/pipeline.md
      - benchmarks/calibration.md
      - benchmarks/characterization_sizes.md
      - benchmarks/calibration_scale.md
      - benchmarks/whole_actor.md
      - benchmarks/identify.md
      - benchmarks/remote.md
      - benchmarks/chip_speed.md
      - benchmarks/throughput.md
      - benchmarks/lif_speed.md
      - benchmarks/live_noise.md
      - benchmarks/convergence.md
      - benchmarks/energy.md
      - benchmarks/sweeps.md
      - benchmarks/mutation.md
  - API reference:
      - api/algorithm.md
      - api/photonics.md
      - api/calibration.md
      - api/remote.md
      - api/callbacks.md
      - api/pipeline.md
  - Lab notes: lab-notes.md
