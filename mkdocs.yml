site_name: opcost_gym
site_description: The cost of perception as part of reinforcement learning, for Gymnasium and Stable-Baselines3.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Wrap your own env: tutorials/wrap-your-env.md
      - Train and fork a budget: tutorials/train-and-fork.md
      - A gate on the frontier: tutorials/frontier.md
      - Random time costs: tutorials/random-time-costs.md
      - When looking takes time: tutorials/when-looking-takes-time.md
      - Sweeps on Ray: tutorials/sweeps.md
  - Concepts: concepts.md
  - Environments: environments.md
  - Command line: command-line.md
  - API reference: api.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - Lab notes: lab-notes.md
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
      handlers:
        python:
          options:
            show_source: false
            show_root_heading: true
            docstring_style: google
            members_order: source
            filters: ["!^_"]
