"""The active inference head controller and its process."""
