"""The arm controller process (active inference or the IK baseline) and the active inference arm."""
