"""Controllers to copy: each a small class that ``aicub control MODULE:CLASS`` runs."""
