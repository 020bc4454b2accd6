"""Component processes: vision, controllers, recorder, replay."""
