"""Studies behind the training recipes: scripts that measure, and the results they wrote (``results.md``)."""
