# `mkdocs build` renders docs/ as a site, the README as its home page (mkdocs is not a
# runtime requirement: `pip install mkdocs` beside the project). The pages link the plots of benchmarks/results/,
# the README and bags/README.md by relative paths outside docs/: on GitHub they resolve, in
# the site they are left as they are (validation below reports them as info, not warnings).
site_name: density_planner_ros
docs_dir: docs
site_dir: site
hooks:
  - tools/mkdocs_hooks.py
nav:
  - Home: index.md
  - Nodes, topics and parameters: nodes.md
  - Risk and its bounds: risk.md
  - Fail-safe behaviour: fail_safe.md
  - Measured figures: figures.md
  - Planning evaluation: evaluation.md
  - Path monitor for Nav2: nav2_monitor.md
  - Bags: bags.md
  - Viewing a run: viewing.md
  - ROS 2 workspace: workspace.md
  - Command line: cli.md
  - Robot files: robots.md
  - Design notes: design.md
markdown_extensions:
  - tables
  - fenced_code
  - toc:
      permalink: true
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: info
  links:
    not_found: info
    anchors: warn
