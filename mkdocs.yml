site_name: emla-cosim
site_description: >-
  DRS-BLF safety-constrained control of a PMSM-driven electromechanical linear actuator as
  FMI 2.0 co-simulation FMUs
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            docstring_style: sphinx
            members_order: source
            show_root_heading: true
nav:
  - Get started: index.md
  - The experiment:
      - What the simulation shows: results.md
      - Metrics: metrics.md
      - Which assumption decides: sensitivity.md
      - Scenarios: scenarios.md
      - "Optimizers: DRS-BLF": results/optimizers/drs-blf.md
      - "Optimizers: PID": results/optimizers/pid.md
      - "Optimizers: DRS-BLF-I": results/optimizers/drs-blf-i.md
  - Tuning: tuning.md
  - Use the FMUs in your tool:
      - Which file, which host: tools.md
      - Hosts and requirements: fmus/README.md
      - SSP: ssp.md
      - The closed loop as one FMU: container.md
      - "FMI 3.0 variants": fmi3.md
      - Your own FMU: byo.md
      - EmlaPlant: fmus/EmlaPlant.md
      - DrsBlfController: fmus/DrsBlfController.md
      - DrsBlfIController: fmus/DrsBlfIController.md
      - PidController: fmus/PidController.md
      - QuinticTrajectory: fmus/QuinticTrajectory.md
      - LoadProfile: fmus/LoadProfile.md
  - Python API:
      - Guide: api.md
      - Reference: reference.md
  - Reference:
      - The plant: plant.md
      - The controllers: controller.md
      - The reference trajectory: planner.md
      - Parameters: parameters.md
      - The master: cosim.md
      - The FMU build: fmi-build.md
      - Hydraulic load: hydraulic-load.md
  - Architecture: architecture.md
  - Benchmarks: benchmarks.md
  - Contributing: contributing.md
  - Changelog: changelog.md
