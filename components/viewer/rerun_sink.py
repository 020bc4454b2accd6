"""Painting the scene's drawings with rerun: the layout, and one ``rr.log`` per drawing.

The timeline is ``sim`` (the messages' sim time, s). The layout (a rerun blueprint): both
eyes' images with their marks, the 3-D scene, the events, and the time series in tabs (F,
the prediction errors, belief against encoders, the real-time factor, everything).
"""

from __future__ import annotations

import cv2
import rerun as rr
import rerun.blueprint as rrb

from components.viewer.scene import Drawing, Erase, Frame, Note, Picture, Points, Series, Strips

TIMELINE = "sim"


def blueprint() -> rrb.Blueprint:
    eyes = rrb.Vertical(
        rrb.Spatial2DView(name="left eye", origin="eyes/left"),
        rrb.Spatial2DView(name="right eye", origin="eyes/right"),
    )
    middle = rrb.Vertical(
        rrb.Spatial3DView(name="scene (root frame, m)", origin="scene"),
        rrb.TextLogView(name="events", origin="events"),
        row_shares=[3, 1],
    )
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="free energy F", origin="plots/free_energy"),
        rrb.TimeSeriesView(name="prediction errors", origin="plots/errors"),
        rrb.Tabs(
            rrb.TimeSeriesView(name="belief and encoders (rad)", origin="plots/joints"),
            rrb.TimeSeriesView(name="real-time factor", origin="plots/rtf"),
            rrb.TimeSeriesView(name="all series", origin="plots"),
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(eyes, middle, plots, column_shares=[2, 3, 3]),
        collapse_panels=True,
    )


def archetype(drawing: Drawing, jpeg_quality: int | None = None) -> rr.AsComponents:
    """The rerun archetype of one drawing (images JPEG-compressed at ``jpeg_quality``)."""
    match drawing:
        case Picture() if jpeg_quality is None:
            return rr.Image(drawing.pixels, color_model="RGB")
        case Picture():  # OpenCV's encoder: a quarter of the time of rerun's own (PIL)
            bgr = cv2.cvtColor(drawing.pixels, cv2.COLOR_RGB2BGR)
            ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            if not ok:
                raise ValueError(f"{drawing.path}: OpenCV could not encode the image")
            return rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg")
        case Points() if drawing.positions.shape[1] == 2:
            return rr.Points2D(
                drawing.positions,
                radii=drawing.radius,
                colors=drawing.colour,
                labels=list(drawing.labels) or None,
            )
        case Points():
            return rr.Points3D(
                drawing.positions,
                radii=drawing.radius,
                colors=drawing.colour,
                labels=list(drawing.labels) or None,
            )
        case Strips():
            return rr.LineStrips3D(list(drawing.strips), colors=drawing.colour, radii=0.004)
        case Series():
            return rr.Scalars(drawing.values)
        case Note():
            return rr.TextLog(drawing.text, level=rr.TextLogLevel.INFO)
        case Erase():
            return rr.Clear(recursive=False)
    raise TypeError(f"not a drawing: {drawing!r}")


class RerunSink:
    """Logs frames into one rerun recording stream."""

    def __init__(self, stream: rr.RecordingStream, jpeg_quality: int | None = None) -> None:
        self.stream = stream
        self.jpeg_quality = jpeg_quality
        self._named: set[str] = set()

    def show(self, frame: Frame) -> None:
        if not frame.drawings:
            return
        self.stream.set_time(TIMELINE, duration=frame.t)
        for drawing in frame.drawings:
            if isinstance(drawing, Series) and drawing.path not in self._named:
                self._named.add(drawing.path)
                self.stream.log(drawing.path, rr.SeriesLines(names=drawing.names), static=True)
            self.stream.log(drawing.path, archetype(drawing, self.jpeg_quality))
