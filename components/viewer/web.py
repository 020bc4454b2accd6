"""aicub's own page: the scene's drawings served to browsers on one port.

One ``websockets`` server (threads, ``websockets.sync``) on ``host:port``: a plain HTTP GET
gets the page's files (``static/``: HTML, JavaScript drawing on canvas 2D, no WebGL, nothing
from the internet), a WebSocket on ``/data`` gets the data. What goes to a browser:

- text, JSON: ``{"type": "hello", "mode": "live" | "record", "window": s, ...}`` first
  (a record's ``start``, ``end`` and ``note``); ``{"type": "state", ...}``, everything shown
  at one time (``timeline.State``; on connecting, and in a record after each
  ``{"seek": t}`` the page sends); live, ``{"type": "frames", "frames": [{"t", "d"}]}`` with
  the drawings since the last send, and ``{"type": "status", ...}`` each second (messages
  dropped, images skipped, malformed messages);
- binary: an eye's JPEG, after a one-line JSON header ``{"path", "t"}`` and ``\\n``.

Nothing waits for a browser: the viewer's thread only puts into each client's
:class:`Inbox` (drawings queued up to a bound, oldest dropped beyond; images latest only), and
each client's own thread sends what is there. Images are JPEG-encoded (OpenCV) at most
``IMAGE_RATE`` times a second per eye (wall time live, sim time in a record); the others are
skipped and counted.
"""

from __future__ import annotations

import contextlib
import http
import json
import logging
import math
import mimetypes
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from importlib import resources

import cv2
import numpy as np
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.sync.server import ServerConnection, serve

from components.viewer.inbox import Delivery, Inbox
from components.viewer.ports import PortInUseError
from components.viewer.scene import (
    COLOURS,
    Drawing,
    Erase,
    Frame,
    Note,
    Picture,
    Points,
    Series,
    Strips,
)
from components.viewer.timeline import Jpeg, State, Timeline

log = logging.getLogger("aicub.view")
#: The server's own lines (each request, each connection) only when something is wrong.
WEB_LOG = logging.getLogger("aicub.view.web")
WEB_LOG.setLevel(logging.WARNING)

#: Images per second per eye sent to browsers, at most.
IMAGE_RATE = 15.0
#: JPEG quality (a raw 320×240 frame is 230 kB; one at 85 about 15 kB).
JPEG_QUALITY = 85
#: Drawing batches a client's queue holds before the oldest is dropped.
CLIENT_QUEUE = 256
#: Seconds between status messages to a live page.
STATUS_PERIOD = 1.0
DATA_PATH = "/data"
JSON_KEY = "json"
STATIC = resources.files("components.viewer") / "static"
PAGES = {"/": "index.html", "/index.html": "index.html", "/view.js": "view.js"}


def jpeg(picture: Picture, quality: int = JPEG_QUALITY) -> Jpeg:
    bgr = cv2.cvtColor(picture.pixels, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"{picture.path}: OpenCV could not encode the image")
    return Jpeg(picture.path, data.tobytes())


def drawing_json(drawing: Drawing) -> dict[str, object]:
    """A drawing as the page reads it (``k``: its kind)."""
    match drawing:
        case Points():
            return {
                "k": "points",
                "path": drawing.path,
                "xy": np.asarray(drawing.positions, float).tolist(),
                "r": drawing.radius,
                "c": list(drawing.colour),
                "labels": list(drawing.labels),
            }
        case Strips():
            strips = [np.asarray(s, float).tolist() for s in drawing.strips]
            return {
                "k": "strips",
                "path": drawing.path,
                "strips": strips,
                "c": list(drawing.colour),
            }
        case Series():
            return {
                "k": "series",
                "path": drawing.path,
                "names": drawing.names,
                "v": drawing.values,
            }
        case Note():
            return {"k": "note", "path": drawing.path, "text": drawing.text}
        case Erase():
            return {"k": "erase", "path": drawing.path}
    raise TypeError(f"not a drawing the page shows: {drawing!r}")


def image_message(t: float, image: Jpeg) -> bytes:
    return json.dumps({"path": image.path, "t": t}).encode() + b"\n" + image.data


def state_messages(state: State) -> list[str | bytes]:
    """The page's messages for ``state``: its JSON, then each eye's image."""
    items = [{**drawing_json(d), "t": t} for t, d in state.items.values()]
    series = {
        path: {"names": names, "t": [s.t for s in samples], "v": [s.values for s in samples]}
        for path, (names, samples) in state.series.items()
    }
    events = [[e.t, e.path, e.text] for e in state.events]
    body = {"type": "state", "t": state.t, "items": items, "series": series, "events": events}
    return [_dumps(body), *(image_message(t, image) for t, image in state.pictures.values())]


def _dumps(value: object) -> str:
    """JSON, a number that is not finite (not JSON) sent as null."""
    return json.dumps(_nulled(value))


def _nulled(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _nulled(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nulled(v) for v in value]
    return value


class WebSink:
    """Frames into the timeline and out to every connected browser.

    ``live``: the page follows the newest time (memory bounded to what it can show, images
    paced on wall time); otherwise a record: all of it kept, the page seeks.
    """

    def __init__(self, live: bool, counts: Callable[[], dict[str, int]] | None = None) -> None:
        self.live = live
        self.timeline = Timeline()
        self.counts = counts or dict
        self.note = ""  # a record's note (cut short), shown on the page
        self.skipped = 0
        self._encoded: dict[str, float] = {}
        self._clients: set[Inbox] = set()
        self._lock = threading.Lock()
        self._forgotten = -math.inf

    def show(self, frame: Frame) -> None:
        if not frame.drawings:
            return
        now = time.monotonic() if self.live else frame.t
        drawings: list[Drawing] = []
        images: list[Jpeg] = []
        for drawing in frame.drawings:
            if not isinstance(drawing, Picture):
                drawings.append(drawing)
            elif 0 <= now - self._encoded.get(drawing.path, -math.inf) < 1 / IMAGE_RATE:
                self.skipped += 1
            else:
                self._encoded[drawing.path] = now
                images.append(jpeg(drawing))
        text = _dumps({"t": frame.t, "d": [drawing_json(d) for d in drawings]}).encode()
        with self._lock:
            self.timeline.add(frame.t, [*drawings, *images])
            if self.live and frame.t - self._forgotten > 1.0:
                self._forgotten = frame.t
                self.timeline.forget_before(frame.t)
            for client in self._clients:
                if drawings:
                    client.put(Delivery(JSON_KEY, text, frame.t))
                for image in images:
                    client.put(Delivery(image.path, image_message(frame.t, image), frame.t))

    def hello(self) -> str:
        body: dict[str, object] = {"type": "hello", "mode": "live" if self.live else "record"}
        body.update(window=self.timeline.window, colours=COLOURS)
        if not self.live:
            body.update(start=self.timeline.start or 0.0, end=self.timeline.end or 0.0)
            body["note"] = self.note
        return _dumps(body)

    def state(self, t: float | None = None) -> list[str | bytes]:
        with self._lock:
            at = self.timeline.end if t is None else t
            return state_messages(self.timeline.state_at(at if at is not None else 0.0))

    @contextlib.contextmanager
    def client(self) -> Iterator[Inbox]:
        inbox = Inbox(lambda key: key != JSON_KEY, CLIENT_QUEUE)
        with self._lock:
            self._clients.add(inbox)
        try:
            yield inbox
        finally:
            with self._lock:
                self._clients.discard(inbox)

    def status(self, inbox: Inbox) -> str:
        counts = self.counts()
        body = {
            "type": "status",
            "dropped": counts.get("dropped", 0) + sum(inbox.dropped.values()),
            "skipped": self.skipped,
            "rejected": counts.get("rejected", 0),
        }
        return _dumps(body)

    # --- one browser's connection (its own thread) -------------------------------------------

    def serve_client(self, connection: ServerConnection) -> None:
        try:
            connection.send(self.hello())
            if self.live:
                self._follow(connection)
            else:
                self._seek(connection)
        except ConnectionClosed:
            pass

    def _follow(self, connection: ServerConnection) -> None:
        with self.client() as inbox:
            _send(connection, self.state())
            last_status = -math.inf
            while True:
                batch = inbox.take(0.2)
                texts = [d.payload.decode() for d in batch if d.key == JSON_KEY]
                if texts:
                    connection.send('{"type": "frames", "frames": [' + ",".join(texts) + "]}")
                for delivery in batch:
                    if delivery.key != JSON_KEY:
                        connection.send(delivery.payload)
                if time.monotonic() - last_status >= STATUS_PERIOD:
                    last_status = time.monotonic()
                    connection.send(self.status(inbox))

    def _seek(self, connection: ServerConnection) -> None:
        _send(connection, self.state())
        for raw in connection:
            try:
                t = float(json.loads(raw)["seek"])
            except (ValueError, KeyError, TypeError) as exc:
                log.warning("a page sent what is not a seek (%s): %.80r", exc, raw)
                continue
            _send(connection, self.state(t))


def _send(connection: ServerConnection, messages: Iterable[str | bytes]) -> None:
    for message in messages:
        connection.send(message)


def static_response(connection: ServerConnection, request: Request) -> Response | None:
    """The page's files for a plain GET; None lets a WebSocket on ``/data`` through."""
    path = request.path.split("?", 1)[0]
    if path == DATA_PATH and request.headers.get("Upgrade", "").lower() == "websocket":
        return None
    name = PAGES.get(path)
    if name is None:
        return connection.respond(http.HTTPStatus.NOT_FOUND, f"{path}: no such page\n")
    body = (STATIC / name).read_bytes()
    kind = mimetypes.guess_type(name)[0] or "application/octet-stream"
    headers = Headers({"Content-Type": f"{kind}; charset=utf-8", "Content-Length": str(len(body))})
    headers["Cache-Control"] = "no-store"
    return Response(200, "OK", headers, body)


@contextlib.contextmanager
def web_server(sink: WebSink, port: int, host: str) -> Iterator[WebSink]:
    """The page and its data on ``host:port`` until the block ends."""
    try:
        server = serve(
            sink.serve_client,
            host,
            port,
            process_request=static_response,
            compression=None,  # JPEG and short JSON: deflate would cost CPU for little
            max_size=2**16,
            logger=WEB_LOG,
        )
    except OSError as exc:
        raise PortInUseError(f"port {port} on {host}: {exc.strerror}") from None
    thread = threading.Thread(target=server.serve_forever, name="web", daemon=True)
    thread.start()
    log.info("serving the view at http://%s:%d/", host, port)
    try:
        yield sink
    finally:
        server.shutdown()
        thread.join(5.0)
