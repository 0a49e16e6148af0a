"""Drives an ergodicd session with a simulated point-mass robot, from Python.

    pip install -r examples/python/requirements.txt    # eclipse-zenoh, once
    python3 examples/python/client.py --connect tcp/127.0.0.1:7447 --session demo --steps 300

Creates the session from a small 2D spec if it does not exist, then closes the loop: the robot
reports its position, the daemon answers with the next desired point, the robot goes there.
Prints one line per 50 steps and a final JSON summary.
"""

import argparse
import json
import sys
import time

try:
    from ergodic_client import DaemonError, ErgodicClient
except ModuleNotFoundError as missing:
    if missing.name != "zenoh":
        raise
    sys.exit("client.py needs Zenoh's Python binding, eclipse-zenoh, which is not installed.\n"
             "Install it (from the repository root):\n"
             "    pip install -r examples/python/requirements.txt")

SPEC = {
    "domain": {"lower": [0.0, 0.0], "upper": [1.0, 1.0]},
    "basis": {"k": 10},
    "reference": {"kind": "gmm", "weights": [0.5, 0.5],
                  "means": [[0.3, 0.3], [0.7, 0.7]],
                  "covariances": [[[0.01, 0.0], [0.0, 0.01]], [[0.01, 0.0], [0.0, 0.01]]]},
    "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 0.5]},
}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447")
    p.add_argument("--prefix", default="ergodic")
    p.add_argument("--session", default="python-demo")
    p.add_argument("--steps", type=int, default=300)
    a = p.parse_args()
    with ErgodicClient(a.connect, a.prefix) as c:
        try:
            info = c.info(a.session)
        except DaemonError as e:
            if e.code != "unknown_session":
                raise
            info = c.create(a.session, SPEC)
        x = info["x0"]
        t0 = time.monotonic()
        metric = None
        for seq in range(info["steps"], info["steps"] + a.steps):
            cmd = c.step(a.session, seq, point=x, stamp_ns=time.monotonic_ns())
            assert cmd["seq"] == seq
            x, metric = cmd["next"], cmd["metric"]
            if seq % 50 == 0:
                print(f"step {seq}: x = {x}, metric = {metric:.4e}", file=sys.stderr)
        refused = {}
        # Bad states are refused with a code, and change nothing.
        for name, point in [("infinite", [float("inf"), 0.0]), ("wrong_size", [0.5])]:
            try:
                c.step(a.session, 10**9, point=point)
            except DaemonError as e:
                refused[name] = e.code
        print(json.dumps({"session": a.session, "steps": a.steps, "final": x, "metric": metric,
                          "refused": refused, "steps_after": c.info(a.session)["steps"],
                          "seconds": round(time.monotonic() - t0, 3)}))


if __name__ == "__main__":
    main()
