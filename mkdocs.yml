# The documentation site: `.venv/bin/mkdocs serve` to read it locally, `.venv/bin/mkdocs build --strict`
# (as .ci/run does) to build it into site/, failing on any warning: a broken link or anchor, a page missing
# from the nav or a nav entry without its page, a docstring the API pages cannot render.
site_name: viac-bench
site_description: A benchmark suite for value-improved actor-critic (VIAC) agents.
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

# Links to repository files outside docs/ (benchmarks/results/, leaderboard/, examples/) are checked and
# copied into the site by this hook; see its docstring. It is a build script, not a page of the site.
hooks:
  - docs/hooks/repo_links.py
exclude_docs: |
  /hooks/

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            docstring_section_style: list

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Using it:
      - What is there: commands.md
      - Tasks: tasks.md
      - Runs: runs.md
      - Experiment files: experiment-files.md
      - Tracking: tracking.md
      - The leaderboard: leaderboard.md
      - Reference boards: boards.md
      - Agents: agents.md
      - Fidelity to the paper: fidelity.md
      - Speed: speed.md
      - Distributed runs on Ray: ray.md
  - Extending it:
      - Writing a plugin: plugins.md
      - Architecture: architecture.md
      - Layout: layout.md
      - Developing: developing.md
  - API reference:
      - Overview: api/index.md
      - Plugin contracts (viac_bench.contracts): api/contracts.md
      - Conformance checks (viac_bench.testing): api/testing.md
      - Critic targets (viac_bench.learning.targets): api/targets.md
      - Registry (viac_bench.core.registry): api/registry.md
      - Store (viac_bench.results.store): api/store.md
      - Statistics (viac_bench.results.stats): api/stats.md
