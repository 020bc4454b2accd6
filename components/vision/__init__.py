"""The stereo vision service: colour-blob detection, stereo triangulation, image/state sync."""
