"""Names to objects: the registries of entry points (suites, tasks, agents, operators) and the agent-spec
grammar that builds an agent from `td3+bon:n=64`. It imports the plugin API (the lowest top-level modules
of `viac_bench`) and nothing above it."""
