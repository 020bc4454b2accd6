"""``aicub video FILE… -o out.mp4 [--both]``: the eyes' images with what the model sees and
predicts drawn on them (:mod:`components.analysis.overlay`), one video frame per image.

The non-image series are read first (:func:`~components.analysis.series.load_run`), then the
images are streamed one by one (a minute of both eyes is ~800 MB raw). With ``--both`` the left
and right images of one instant (same sim time ``t``) go side by side; an image whose partner
was not recorded is skipped. Frames play at ``--fps`` (default 30, the robot server's camera
rate: real time in simulation seconds).

Encoding: OpenCV's VideoWriter with the ``mp4v`` fourcc for ``.mp4`` (what
opencv-python-headless writes without an external H.264 encoder); if it cannot open an mp4
writer, it says so and writes ``<name>.avi`` with MJPG instead. ``.avi`` asks for MJPG directly.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from components.analysis.overlay import draw, legend, marks_at
from components.analysis.series import Run, images, load_run
from components.records import failure
from kinematics import ICubModel, PinholeCamera, nominal_model
from protocols.messages import Image

#: Two eyes' stamps closer than this (s) are one instant.
PAIR_TOLERANCE = 1e-4
FOURCC = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".avi": "MJPG"}


@dataclass(frozen=True)
class VideoFile:
    path: Path
    frames: int
    fourcc: str
    size: tuple[int, int]  # width, height
    #: Why the requested container could not be written (then ``path`` is the .avi fallback).
    fallback: str | None = None


def open_writer(
    path: Path, fps: float, size: tuple[int, int]
) -> tuple[cv2.VideoWriter, Path, str, str | None]:
    """A writer for ``path``, or for the MJPG ``.avi`` fallback; raises OSError if neither."""
    fourcc = FOURCC.get(path.suffix.lower(), "mp4v")
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    if writer.isOpened():
        return writer, path, fourcc, None
    writer.release()
    problem = f"OpenCV cannot write {path.suffix or 'this file'} with fourcc {fourcc!r} here"
    fallback = path.with_suffix(".avi")
    writer = cv2.VideoWriter(str(fallback), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    if not writer.isOpened():
        writer.release()
        raise OSError(f"{problem}, nor {fallback} with MJPG")
    return writer, fallback, "MJPG", problem


def paired(stream: Iterable[tuple[str, Image]]) -> Iterator[tuple[Image, Image]]:
    """(left, right) images of the same instant, in record order; unpaired ones dropped."""
    waiting: dict[str, Image] = {}
    for eye, image in stream:
        other = waiting.pop("right" if eye == "left" else "left", None)
        if other is not None and abs(other.t - image.t) <= PAIR_TOLERANCE:
            yield (image, other) if eye == "left" else (other, image)
        else:
            waiting[eye] = image  # its partner may follow; an older unpaired one is dropped


def frame(run: Run, model: ICubModel, views: Sequence[tuple[str, Image]], scale: int) -> np.ndarray:
    """One video frame: each (eye, image) annotated, side by side, a legend strip below."""
    panels = []
    for eye, image in views:
        camera = PinholeCamera.from_matrix(image.width, image.height, image.K)
        marks = marks_at(run, eye, image.t, camera, model)
        panels.append(draw(image.array(), marks, f"{eye}  t = {image.t:7.3f} s", scale))
    row = np.hstack(panels)
    return np.vstack([row, legend(row.shape[1])])


def write_video(
    paths: Sequence[str | Path],
    output: str | Path,
    both: bool = False,
    fps: float = 30.0,
    scale: int = 2,
    model: ICubModel | None = None,
) -> VideoFile:
    """Write the video of the run in ``paths``; raises ValueError if no image was recorded."""
    model = model or nominal_model()
    run = load_run(paths)
    Path(output).parent.mkdir(parents=True, exist_ok=True)
    stream = images(paths, ("left", "right") if both else ("left",))
    views: Iterator[Sequence[tuple[str, Image]]] = (
        ((("left", a), ("right", b)) for a, b in paired(stream))
        if both
        else ((("left", image),) for _, image in stream)
    )
    writer = None
    count = 0
    try:
        for view in views:
            picture = frame(run, model, view, scale)
            if writer is None:
                size = (picture.shape[1], picture.shape[0])
                writer, path, fourcc, fallback = open_writer(Path(output), fps, size)
            writer.write(picture)
            count += 1
    finally:
        if writer is not None:
            writer.release()
    if writer is None:
        which = "left and right" if both else "left"
        raise ValueError(f"no {which} eye images in the record: nothing to make a video of")
    return VideoFile(path, count, fourcc, size, fallback)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aicub video",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("files", nargs="+", type=Path, help="MCAP record (a rotated run: all)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="video file (.mp4)")
    parser.add_argument("--both", action="store_true", help="both eyes side by side")
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--scale", type=int, default=2, help="image enlargement (default 2)")
    args = parser.parse_args(argv)
    if not args.fps > 0 or args.scale < 1:
        parser.error("--fps must be positive and --scale at least 1")
    try:
        video = write_video(args.files, args.output, args.both, args.fps, args.scale)
    except Exception as exc:  # any record: a one-line reason, never a traceback
        return failure.report("aicub video", exc)
    if video.fallback:
        print(f"aicub video: {video.fallback}; wrote {video.path} (MJPG) instead", file=sys.stderr)
    width, height = video.size
    print(f"{video.path}: {video.frames} frames, {width}×{height}, {video.fourcc}")
    return 0
