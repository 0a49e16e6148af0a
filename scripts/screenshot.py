#!/usr/bin/env python3
"""Saves a screenshot of the real Rerun viewer showing a recording.

Usage: scripts/screenshot.py RECORDING.rrd OUT.png [WIDTHxHEIGHT]

The viewer (rerun-sdk 0.36.3) runs headless on Mesa's software Vulkan (llvmpipe), so no GPU
or display is needed. It is asked for the picture over gRPC once its start-up notifications
have faded, which `--screenshot-to` does not wait for.
"""

import os
import socket
import subprocess
import sys
import time

from rerun.experimental import ViewerClient


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    if len(sys.argv) not in (3, 4):
        print(__doc__, file=sys.stderr)
        return 2
    rrd, out = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    size = sys.argv[3] if len(sys.argv) == 4 else "1600x1000"
    if not os.path.isfile(rrd):
        print(f"{rrd}: no such recording", file=sys.stderr)
        return 2
    port = free_port()
    viewer = subprocess.Popen(
        ["rerun", rrd, "--headless", "--bind", "127.0.0.1", "--port", str(port),
         "--window-size", size],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.time() + 60
        while True:
            if viewer.poll() is not None:
                print(viewer.stderr.read().decode(errors="replace"), file=sys.stderr)
                print("the viewer exited before the screenshot", file=sys.stderr)
                return 1
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    print("the viewer is not listening after 60 s", file=sys.stderr)
                    return 1
                time.sleep(0.2)
        time.sleep(12)  # the recording loads and the start-up notifications fade
        if os.path.exists(out):
            os.remove(out)
        ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy").save_screenshot(out)
        deadline = time.time() + 30
        while not os.path.exists(out) or os.path.getsize(out) == 0:
            if time.time() > deadline:
                print(f"no screenshot at {out} after 30 s", file=sys.stderr)
                return 1
            time.sleep(0.2)
        time.sleep(1)  # let the writer finish
        print(f"wrote {out}")
        return 0
    finally:
        viewer.terminate()
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()


if __name__ == "__main__":
    sys.exit(main())
