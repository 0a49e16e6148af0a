"""A Python client of ergodicd over Zenoh, speaking the JSON encoding of protocol/README.md.

    pip install -r examples/python/requirements.txt    # eclipse-zenoh==1.10.2

    from ergodic_client import ErgodicClient
    with ErgodicClient("tcp/127.0.0.1:7447") as c:
        info = c.create("arm1", spec)            # spec: the TOML tables as a dict
        cmd = c.step("arm1", seq=0, point=info["x0"])
        print(cmd["next"], cmd["metric"])

Everything here is in the protocol README; this file is one way to write it down.
"""

import json
import time

import zenoh

VERSION = 2
JSON = "application/json"


class DaemonError(Exception):
    """The daemon refused a request: `code`, `message`, `field` and `seq` as it sent them."""

    def __init__(self, error):
        self.code = error.get("code")
        self.field = error.get("field")
        self.seq = error.get("seq")
        super().__init__(f"{self.code}: {error.get('message')}"
                         + (f" [field {self.field}]" if self.field else ""))


class ErgodicClient:
    """A Zenoh peer that connects to one endpoint, listens nowhere and does not scout."""

    def __init__(self, endpoint="tcp/127.0.0.1:7447", prefix="ergodic", timeout=30.0):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.prefix = prefix
        self.timeout = timeout

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.session.close()

    def _query(self, key, message, attempt=None):
        """Sends `message` to `key` and returns the first reply's message. No reply yet (the
        daemon is starting) and `unavailable` (it is restoring its sessions) are retried every
        0.1 s until the timeout; with `attempt` (seconds), so is a query left unanswered that
        long (one routed to a daemon that died may never be answered)."""
        payload = json.dumps({"version": VERSION, "message": message})
        deadline = time.monotonic() + self.timeout
        while True:
            left = max(deadline - time.monotonic(), 0.001)
            replies = self.session.get(key, payload=payload, encoding=zenoh.Encoding(JSON),
                                       target=zenoh.QueryTarget.ALL,
                                       consolidation=zenoh.ConsolidationMode.NONE,
                                       timeout=left if attempt is None else min(left, attempt))
            for reply in replies:
                if reply.ok is None:
                    # Zenoh's answer to a query routed but not answered within its timeout.
                    if reply.err.payload.to_string() == "Timeout":
                        break
                    raise RuntimeError(f"zenoh error reply on {key}: {reply.err.payload.to_string()}")
                env = json.loads(reply.ok.payload.to_string())
                if env.get("version") != VERSION:
                    raise RuntimeError(f"reply of protocol version {env.get('version')}")
                msg = env["message"]
                if isinstance(msg, dict) and "error" in msg:
                    if msg["error"]["code"] == "unavailable" and time.monotonic() < deadline:
                        break
                    raise DaemonError(msg["error"])
                return msg
            if time.monotonic() + 0.1 >= deadline:
                raise TimeoutError(f"no reply on {key} within {self.timeout} s: is ergodicd running?")
            time.sleep(0.1)

    def _admin(self, op, message):
        return self._query(f"{self.prefix}/admin/{op}", message)

    def create(self, session, spec, orientation=None):
        """Creates a session; `orientation` = {"first_dim": 3, "base": [w, x, y, z]} or None."""
        msg = {"create_session": {"session": session, "spec": spec, "orientation": orientation}}
        return self._admin("create", msg)["session_info"]

    def info(self, session):
        return self._admin("info", {"info": {"session": session}})["session_info"]

    def list(self):
        return self._admin("list", "list")["sessions"]

    def reset(self, session):
        self._admin("reset", {"reset": {"session": session}})

    def snapshot(self, session):
        self._admin("snapshot", {"snapshot": {"session": session}})

    def delete(self, session):
        self._admin("delete", {"delete": {"session": session}})

    def stats(self):
        return self._admin("stats", "get_stats")["stats"]

    def step(self, session, seq, point=None, pose=None, agent=0, stamp_ns=0):
        """One request/response step; give `point` (a list) or `pose` ({position, orientation}).
        Unanswered for 1 s, the same state (same seq) is sent again: the daemon applies a seq
        once and answers a repeat with the same command."""
        observation = {"point": list(point)} if pose is None else {"pose": pose}
        state = {"session": session, "agent": agent, "seq": seq, "stamp_ns": stamp_ns,
                 "observation": observation}
        key = f"{self.prefix}/{session}/step"
        return self._query(key, {"state": state}, attempt=1.0)["command"]
