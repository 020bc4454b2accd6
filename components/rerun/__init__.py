"""What ``aicub rerun`` computes from a record: the plan of a re-run, and its divergence."""
