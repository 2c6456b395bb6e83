"""Serve Foxglove Studio's web app with one recording and the gridswarm layout.

    python viewers/studio/serve.py RUN.mcap [--port N]

Prints ``http://127.0.0.1:PORT/?ds=remote-file&ds.url=...`` (open it in a browser) and serves
until stopped. The app is the web bundle of the open-source ``@foxglove/studio-base`` package
that ``make foxglove-check`` installs under ``viewers/check/node_modules`` (with React 17, which
that bundle expects beside it); ``index.html`` and ``host.js`` here mount it. The recording is
served with HTTP range requests, which Studio's remote-file source reads MCAP indexes by.
"""

from __future__ import annotations

import argparse
import http.server
import io
import os
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MODULES = HERE.parent / "check" / "node_modules"
ROUTES = {
    "studio": MODULES / "@foxglove" / "studio-base" / "assets",
    "react": MODULES / "react" / "umd",
    "react-dom": MODULES / "react-dom" / "umd",
}
_RANGE = re.compile(r"bytes=(\d*)-(\d*)$")


class _Handler(http.server.SimpleHTTPRequestHandler):
    """Serves the page, the app, the layout and :attr:`mcap` as ``run.mcap`` (with ranges)."""

    mcap = Path("run.mcap")

    def translate_path(self, path: str) -> str:
        parts = path.split("?", 1)[0].lstrip("/").split("/", 1)
        if parts[0] == "run.mcap":
            return str(self.mcap)
        if parts[0] == "layout.json":
            return str(HERE.parent / "foxglove-layout.json")
        if parts[0] in ROUTES and len(parts) == 2 and ".." not in parts[1]:
            return str(ROUTES[parts[0]] / parts[1])
        name = parts[0] or "index.html"
        return str(HERE / name) if name in ("index.html", "host.js") else str(HERE / "-")

    def send_head(self) -> io.BufferedIOBase | None:
        wanted = _RANGE.match(self.headers.get("Range", ""))
        path = Path(self.translate_path(self.path))
        if wanted is None or not path.is_file():
            return super().send_head()
        size = path.stat().st_size
        first, last = wanted.groups()
        start = int(first) if first else max(size - int(last or 0), 0)
        end = min(int(last), size - 1) if first and last else size - 1
        if start > end:
            self.send_error(416)
            return None
        with path.open("rb") as f:
            f.seek(start)
            body = f.read(end - start + 1)
        self.send_response(206)
        self.send_header("Content-Type", self.guess_type(str(path)))
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        return io.BytesIO(body)

    def end_headers(self) -> None:
        self.send_header("Accept-Ranges", "bytes")
        super().end_headers()

    def log_message(self, *args: object) -> None:
        pass


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mcap", type=Path, help="the recording (run.mcap)")
    parser.add_argument("--port", type=int, default=0, help="port (default: a free one)")
    args = parser.parse_args()
    if not args.mcap.is_file():
        print(f"serve.py: {args.mcap}: no such file", file=sys.stderr)
        return 2
    missing = [str(p) for p in ROUTES.values() if not p.is_dir()]
    if missing:
        print(f"serve.py: {missing[0]} is missing: run `make foxglove-check` first",
              file=sys.stderr)  # fmt: skip
        return 2
    os.chdir(HERE)
    handler = type("Handler", (_Handler,), {"mcap": args.mcap.resolve()})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", args.port), handler)
    base = f"http://127.0.0.1:{server.server_address[1]}"
    print(f"{base}/?ds=remote-file&ds.url={base}/run.mcap", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
