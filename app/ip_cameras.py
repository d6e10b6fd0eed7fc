"""Recorded footage served as live IP cameras (`vfs ip-cameras`): one MJPEG stream over HTTP
per camera, as many IP cameras serve, so that a crew can rehearse a live show (and the
tests and drills can run one) through the live path without cameras.

Every camera's frame k goes out at the same time, `start + k / fps` on one clock, as
genlocked cameras deliver, and the footage loops. A client that connects late starts at
the current frame, as it would with a real camera. JPEG is lossy, so a live show of these
streams does not give `vfs estimate`'s numbers for the footage: it is a rehearsal of the
path, not a replay to compare (use a lossless recorded show for that).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2

from app.video import read_frames

JPEG_QUALITY = 90


def footage_videos(folder: Path) -> dict[str, Path]:
    """Camera name -> video of a footage folder (`vfs synth`'s layout: <camera>.mkv, and
    background_<camera>.mkv, which is left out); ValueError when it holds none."""
    from app.video import VIDEO_SUFFIXES

    videos = {
        p.stem: p
        for p in sorted(Path(folder).iterdir())
        if p.suffix.lower() in VIDEO_SUFFIXES and not p.stem.startswith("background_")
    }
    if not videos:
        raise ValueError(f"{folder} holds no camera videos (<camera>.mkv, as vfs synth writes them)")
    return videos


class IpCameras:
    """Serve `videos` (camera name -> footage) at `fps` on http://HOST:PORT/<camera>.mjpg
    (`urls`) until `close`; `connections` counts the clients each stream has had.
    `port` 0 takes a free one."""

    def __init__(self, videos: Mapping[str, Path], fps: float = 100.0, host: str = "127.0.0.1", port: int = 0) -> None:
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.fps = fps
        self.jpegs = {name: [self._encode(f) for f in read_frames(path)] for name, path in videos.items()}
        self.connections = dict.fromkeys(self.jpegs, 0)
        self.start = time.time()
        self.closed = threading.Event()
        self.server = ThreadingHTTPServer((host, port), self._handler())
        self.server.daemon_threads = True
        self._thread = threading.Thread(target=self.server.serve_forever, name="ip-cameras", daemon=True)
        self._thread.start()
        self.port = int(self.server.server_address[1])
        self.urls = {n: f"http://{host}:{self.port}/{n}.mjpg" for n in self.jpegs}

    @staticmethod
    def _encode(frame: object) -> bytes:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])  # type: ignore[call-overload]
        if not ok:
            raise ValueError("a frame could not be encoded as JPEG")
        return bytes(buf.tobytes())

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        cameras = self

        class Stream(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                name = self.path.strip("/").removesuffix(".mjpg")
                if name not in cameras.jpegs:
                    self.send_error(404, f"no camera {name!r}; cameras: {', '.join(cameras.jpegs)}")
                    return
                cameras.connections[name] += 1
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                frames = cameras.jpegs[name]
                k = int((time.time() - cameras.start) * cameras.fps) + 1
                try:
                    while not cameras.closed.is_set():
                        wait = cameras.start + k / cameras.fps - time.time()
                        if wait > 0:
                            time.sleep(wait)
                        jpeg = frames[k % len(frames)]
                        head = f"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                        self.wfile.write(head.encode() + jpeg + b"\r\n")
                        k += 1
                except OSError:
                    return  # the client went away

            def log_message(self, format: str, *args: object) -> None:
                pass

        return Stream

    def close(self) -> None:
        self.closed.set()
        self.server.shutdown()
        self.server.server_close()

    def __enter__(self) -> IpCameras:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
