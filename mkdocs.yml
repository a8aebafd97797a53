site_name: rosam
site_description: Range-only SLAM, a sliding-window iSAM2 smoother beside a reference EKF
docs_dir: docs
strict: true
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Commands: commands.md
  - Sources and formats: sources.md
  - Devices: devices.md
  - Live: live.md
  - Estimators: estimators.md
  - Several robots: robots.md
  - Evaluation: evaluation.md
  - Results: results.md
  - Bench and tune: bench.md
  - Configuration reference: configuration.md
  - Tests and layout: development.md
