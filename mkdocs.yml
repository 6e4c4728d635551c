# The docs site: `.venv/bin/mkdocs build --strict` (CI does, into out/site) or `mkdocs serve`.
# The reference pages are generated: `python tools/gen_docs.py` (tests/test_docs.py checks they are current).
site_name: dmpfc-pitch
site_description: Pitch-axis flight software by decomposed-model predictive functional control (Škrjanc 2006)
docs_dir: docs
theme:
  name: mkdocs
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - attr_list
  - admonition
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - User guide:
      - Onboard deployment: guide/onboard.md
      - SIL on a desk: guide/sil.md
      - Faulty nodes and fault scenarios: guide/faults.md
      - Monte Carlo campaigns: guide/campaigns.md
      - Timing qualification: guide/timing.md
      - Ground stations: guide/ground-stations.md
      - The paper's study offline: guide/study.md
  - Reference:
      - Configuration: reference/configuration.md
      - MAVLink parameters: reference/parameters.md
      - Command line: reference/cli.md
      - Events: reference/events.md
  - Design:
      - The paper's open choices: design/paper-choices.md
      - Tuning: design/tuning.md
      - The flight software inside: design/architecture.md
      - ICD notes: design/icd-notes.md
      - ICD revision 3 (proposed): icd-revision-3.md
  - Testing policy: testing.md
  - Results:
      - results/index.md
      - Campaign, offline tier: results/campaign-offline.md
      - Campaign, default file: results/campaign-default.md
      - Campaign, SIL tier: results/campaign-sil.md
      - Robust-design search: results/tune.md
      - Timing qualification: results/timing-qualification.md
      - Fault scenarios: results/faults.md
      - Control step: results/control-step.md
      - Offline plant and study: results/offline-plant.md
      - CAN codec: results/can-codec.md
      - Executive: results/executive.md
      - Control group and latency: results/control-group.md
      - Lockstep and real-time SIL: results/sil.md
      - Ground link: results/ground-link.md
      - Gyro stream protection: results/gyro-stream.md
      - Start-up and restart: results/startup.md
      - Log download: results/log-download.md
      - Parameter fetch (MAVProxy): results/param-fetch.md
      - Stall knob: results/stall-knob.md
      - Test suite under load: results/test-suite.md
