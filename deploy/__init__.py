"""Deployment: the zenoh router, the process supervisor, deployment files and the CLI."""
