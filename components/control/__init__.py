"""The controller shell: the interface every controller implements and the loop that runs it."""
