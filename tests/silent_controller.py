"""A controller class that loads, starts and never commands: a swap to it fails (the robot
hears nothing from it within the handover), for the tests of what a failed swap keeps."""

from __future__ import annotations

from components.control.controller import Command, Inputs


class Silent:
    parts = ("torso", "right_arm")
    period = 0.02

    def reset(self, t: float, encoders: dict[str, float]) -> None:
        pass

    def update(self, inputs: Inputs) -> Command:
        raise RuntimeError("this controller never commands (a test's)")
