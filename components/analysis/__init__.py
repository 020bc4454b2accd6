"""Looking at a recorded run: time series, the paper's figures, annotated video, Foxglove export.

- :mod:`~components.analysis.series`: a record → numpy arrays per stream (pure reading);
- :mod:`~components.analysis.errors`: errors to the target derived from them;
- :mod:`~components.analysis.plots`: ``aicub plot`` (matplotlib PNGs);
- :mod:`~components.analysis.overlay`, :mod:`~components.analysis.video`: ``aicub video``;
- :mod:`~components.analysis.foxglove`: ``aicub export --foxglove`` (Foxglove's well-known
  schemas, JSON encoding, every message validated).
"""
