"""The learning building blocks plugins assemble agents from: replay (`buffer`, `prioritized`, hindsight
relabeling in `her`), the critic-target math (`targets`, with its fused paths in `kernels`), the shared
off-policy pieces (`offpolicy`, `hyperparameters`) and observation normalization (`normalization`)."""
