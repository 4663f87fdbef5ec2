"""Tasks and agents that break on purpose (see pyproject.toml): the faults a third-party plugin can bring."""
