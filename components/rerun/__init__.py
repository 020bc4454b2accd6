"""``aicub rerun``: a component run again, in lockstep, on the inputs of a record."""
