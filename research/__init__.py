"""Studies behind the training recipes, outside the installed package: scripts that measure (run from the
repository: ``python -m research.seeds ...``), the results they wrote (``results.md``), and ``ship``, the
maintainer's tool that copies a trained policy into ``policies/checkpoints``."""
