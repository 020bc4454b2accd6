"""The seed paper's experiments, run on the full multi-process stack and measured from records."""
