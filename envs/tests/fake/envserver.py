"""A stand-in environment server for envs/tests/external.rs: stdlib only, with a misbehaviour
chosen by the spec's id (`gym:ok`, `gym:exit-at-start`, `gym:bad-length`, `gym:hang-on-step`,
`gym:bad-box`, `gym:garbage-hello`). Frames are 16x16; `ok` ends its episode after 3 steps."""

import json
import os
import struct
import sys
import time

spec = sys.argv[-1]
mode = spec.split(":", 1)[1].split(",")[0]
out = sys.stdout.buffer


def send(kind, body):
    out.write(struct.pack("<IB", len(body) + 1, kind) + body)
    out.flush()


def obs(reward, term, boxes):
    body = struct.pack("<fBBH", reward, term, 0, len(boxes))
    for t, box in boxes:
        body += struct.pack("<Bffff", t, *box)
    return body + bytes([9]) * (16 * 16 * 3)


if mode == "exit-at-start":
    sys.stderr.write("fake server: no such game\n")
    sys.exit(3)
if mode == "bad-length":
    out.write(struct.pack("<I", 0xFFFFFFF0))
    out.flush()
    time.sleep(5)
    sys.exit(0)
if mode == "garbage-hello":
    send(0, b"{not json")
    time.sleep(5)
    sys.exit(0)
hello = {"protocol": 1, "action_names": ["left", "right"], "type_names": ["dot"], "agent_type": 0, "width": 16, "height": 16}
send(0, json.dumps(hello).encode())
steps = 0
while True:
    head = sys.stdin.buffer.read(4)
    if len(head) < 4:
        sys.exit(0)
    body = sys.stdin.buffer.read(struct.unpack("<I", head)[0])
    kind = body[0]
    if kind == 3:
        sys.exit(0)
    if kind == 1:
        steps = 0
        send(1, obs(0.0, 0, [(0, (1.0, 2.0, 5.0, 4.0))]))
        continue
    steps += 1
    if mode == "hang-on-step":
        time.sleep(30)
    if mode == "bad-box":
        send(1, obs(0.0, 0, [(0, (1.0, 2.0, 99.0, 4.0))]))
        continue
    send(1, obs(1.0, int(steps >= 3), [(0, (1.0 + steps, 2.0, 5.0 + steps, 4.0))]))
