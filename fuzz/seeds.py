#!/usr/bin/env python3
"""Writes each fuzz target's seed inputs into fuzz/corpus/<target>/ (gitignored), from the
sources of truth in the repository: the protocol README's JSON and bincode examples, the
example specs and samples, the store's file layouts (daemon/src/store/) and the CDR
fixtures (protocol/src/ros/cdr_fixtures.txt). Regenerated on
every run of scripts/fuzz.sh, so seeds follow the README; libFuzzer adds what it finds."""

import json
import pathlib
import re
import struct
import sys
import tomllib
import zlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
CORPUS = ROOT / "fuzz" / "corpus"


def put(target, name, data):
    d = CORPUS / target
    d.mkdir(parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    (d / f"seed-{name}").write_bytes(data)


# bincode 2, little-endian, fixed-width integers (protocol/README.md, "bincode").
def u8(v):
    return struct.pack("<B", v)


def u16(v):
    return struct.pack("<H", v)


def u32(v):
    return struct.pack("<I", v)


def u64(v):
    return struct.pack("<Q", v)


def f64s(vs):
    return b"".join(struct.pack("<d", v) for v in vs)


def string(s):
    b = s.encode()
    return u64(len(b)) + b


def vec_f64(vs):
    return u64(len(vs)) + f64s(vs)


def some(b):
    return u8(1) + b


NONE = u8(0)


def readme_examples():
    """(name, JSON text) and (name, bincode bytes) of every example the README marks."""
    text = (ROOT / "protocol" / "README.md").read_text()
    jsons = re.findall(r"<!-- json-(?:example|input): (\w+) -->\s*```json\n(.*?)\n```", text, re.S)
    bins = []
    for name, block in re.findall(
        r"<!-- bincode-example: (\w+) -->\n\n((?:    [0-9a-f]{2}(?: [0-9a-f]{2})*.*\n)+)", text
    ):
        data = bytearray()
        for line in block.splitlines():
            hexes = re.match(r"    ((?:[0-9a-f]{2} ?)+)", line)
            if hexes:
                data += bytes.fromhex(hexes.group(1).replace(" ", ""))
        bins.append((name, bytes(data)))
    return jsons, bins


def example_specs():
    """(name, TOML text, spec as JSON-able dict with samples inline) of examples/*.toml."""
    out = []
    for p in sorted((ROOT / "examples").glob("*.toml")):
        text = p.read_text()
        spec = tomllib.loads(text)
        ref = spec.get("reference", {})
        if ref.get("kind") == "samples" and "file" in ref:
            rows = (p.parent / ref.pop("file")).read_text().splitlines()[1:9]
            ref["samples"] = [[float(v) for v in r.split(",")] for r in rows]
        out.append((p.stem, text, spec))
    return out


def main():
    jsons, bins = readme_examples()
    if not jsons or not bins:
        sys.exit("seeds.py: no examples found in protocol/README.md")
    specs = example_specs()
    version = json.loads(jsons[0][1])["version"]

    # Requests in JSON: the README's, and a create request per example spec.
    for name, text in jsons:
        put("decode_json", f"readme-{name}", text)
    for name, _, spec in specs:
        env = {"version": version, "message": {"create_session": {
            "session": name, "spec": spec, "orientation": None}}}
        put("decode_json", f"create-{name}", json.dumps(env))
    put("decode_json", "create-orientation", json.dumps({"version": version, "message": {
        "create_session": {"session": "o", "spec": specs[0][2],
                           "orientation": {"first_dim": 3, "base": [1.0, 0.0, 0.0, 0.0]}}}}))

    # Requests in bincode: the README's, one create per example spec, and the small messages.
    for name, data in bins:
        put("decode_bincode", f"readme-{name}", data)
    head = u16(version)
    for name, _, spec in specs:
        put("decode_bincode", f"create-{name}",
            head + u32(0) + string(name) + string(json.dumps(spec)) + NONE)
    put("decode_bincode", "create-orientation", head + u32(0) + string("o")
        + string(json.dumps(specs[0][2])) + some(u32(3) + f64s([1, 0, 0, 0])))
    put("decode_bincode", "state-pose", head + u32(2) + string("arm6") + u32(0) + u64(8)
        + u64(1010000) + u32(1) + f64s([0.5, 0.5, 0.5, 0.0, 1.0, 0.0, 0.0]))
    for i, op in [(4, "info"), (5, "reset"), (6, "snapshot"), (7, "delete")]:
        put("decode_bincode", op, head + u32(i) + string("arm1"))
    put("decode_bincode", "get_stats", head + u32(10))

    # Specs: the example TOML files, and the same specs as JSON.
    for name, text, spec in specs:
        put("spec_toml", name, text)
        put("spec_json", name, json.dumps(spec))
    for name, text in jsons:
        msg = json.loads(text)["message"]
        if isinstance(msg, dict) and "create_session" in msg:
            put("spec_json", f"create-{name}", json.dumps(msg["create_session"]))

    # Samples: the example CSV's first rows, with and without its header.
    rows = (ROOT / "examples" / "insertion-6d-demos.csv").read_text().splitlines()
    put("samples_csv", "header", "\n".join(rows[:20]) + "\n")
    put("samples_csv", "plain", "# comment\n\n" + "\n".join(rows[1:20]))

    # Session files (daemon/src/store/): create.json, what.bin, snapshot.bin, cut from one
    # input by two u16 lengths (fuzz_targets/store_files.rs).
    create = json.dumps({"session": "arm1", "spec": specs[0][2], "orientation": None})
    core = lambda r0, n, r1: u32(r0) + u32(n) + u32(r1) + vec_f64([0.5] * (r0 * n * r1))
    train = u64(2) + core(1, 3, 2) + core(2, 3, 1)
    what = train + u64(1234) + some(string("rec/arm1.rec"))
    command = (string("arm1") + u32(0) + u64(7) + u64(1000000) + vec_f64([0.1, -0.1])
               + vec_f64([0.5, 0.5]) + NONE + f64s([0.25]) + u32(42))
    point = u32(0) + vec_f64([0.25, 0.5])
    body = u64(3) + train + u64(3) + u8(0) + u8(1)
    snap_v2 = b"ergsnap2" + body + u64(1) + u32(0) + command + some(point)
    snap_v1 = body + u64(1) + u32(0) + command
    for name, snap in [("v2", snap_v2), ("v1", snap_v1)]:
        c, w = create.encode(), what
        put("store_files", name, u16(len(c)) + c + u16(len(w)) + w + snap)

    # Logs (fuzz_targets/wal_records.rs): a control byte (keep no CRC as written), a file
    # count byte, then framed records: State, Reset and Observed.
    def framed(payload):
        return u32(len(payload)) + u32(zlib.crc32(payload)) + payload

    state = lambda i: u32(0) + u64(i) + u64(5) + u32(1) + u64(i + 10) + u64(7) + vec_f64([0.25, 0.5])
    reset = lambda i: u32(1) + u64(i) + u64(5)
    observed = lambda i: (u32(2) + u64(i) + u64(5) + u32(1) + u64(i + 10) + u64(7) + point
                          + vec_f64([0.25, 0.5]))
    log = framed(state(0)) + framed(reset(1)) + framed(observed(2)) + framed(observed(3))
    for files in range(3):
        put("wal_records", f"log-{files + 1}", u8(0) + u8(files) + log)
    put("wal_records", "torn", u8(0) + u8(0) + log[:-3])
    # The CDR fixtures Cyclone DDS wrote (protocol/src/ros/cdr_fixtures.txt), and a moving
    # state's log record (variant 3: the observation, then its velocity).
    moving = (u32(3) + u64(4) + u64(5) + u32(1) + u64(14) + u64(7) + point
              + vec_f64([0.1, -0.2]) + vec_f64([0.25, 0.5]))
    put("wal_records", "moving", u8(0) + u8(0) + log + framed(moving))
    # A standby's copy (fuzz_targets/standby_copy.rs): a control byte, create.json, what.bin and
    # snapshot.bin by u16 lengths, then the records from the snapshot's index (3) on; and one
    # with no snapshot, its records from 0.
    c = create.encode()
    put("standby_copy", "snapshot", u8(0) + u16(len(c)) + c + u16(len(what)) + what
        + u16(len(snap_v2)) + snap_v2 + framed(reset(3)) + framed(observed(4)))
    put("standby_copy", "no-snapshot", u8(0) + u16(len(c)) + c + u16(len(what)) + what
        + u16(0) + log)
    fixtures = ROOT / "protocol" / "src" / "ros" / "cdr_fixtures.txt"
    for line in fixtures.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            f = json.loads(line)
            put("ros_cdr", f"{f['name']}-{f['endian']}", bytes.fromhex(f["cdr"]))
    print(f"seeds.py: seeds written under {CORPUS.relative_to(ROOT)}/")


if __name__ == "__main__":
    main()
