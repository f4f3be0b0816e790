site_name: panda-manip
site_description: MuJoCo Franka Panda manipulation envs, a KOMO-like planner without a simulator, and learning from the planner
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy, search.highlight]
nav:
  - Home: index.md
  - Environments: envs.md
  - Many envs, many machines: scale.md
  - Planning: planning.md
  - Planning as policy: planner-policy.md
  - Learning: learning.md
  - Commands: commands.md
  - Architecture: architecture.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
