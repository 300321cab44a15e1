"""The environment server orla starts for an external instance: ``python -m orla.envserver SPEC``.

orla (``envs/src/external/``) runs one server per external instance (``gym:ID``,
``ocatari:GAME``, ``hackatari:GAME,modifs=...``) and speaks to it over stdin and stdout. The wire
format has one definition, ``envs/src/external/protocol.rs``; this file is its server side.
Anything else the environment prints goes to stderr (orla quotes its last lines when the server
fails). Every failure is sent as an error message before the server exits with status 1.
"""

import json
import os
import struct
import sys

PROTOCOL_VERSION = 1

HELLO, OBSERVATION, ERROR = 0, 1, 2
RESET, STEP, CLOSE = 1, 2, 3

# The defaults orla declares for each family (envs/src/external/mod.rs); orla sends the spec in
# canonical form, so a key missing here means its default.
DEFAULTS = {
    "gym": {"width": "96", "height": "96", "frameskip": "1", "max_steps": "0"},
    "ocatari": {
        "width": "96",
        "height": "128",
        "frameskip": "4",
        "noop_max": "30",
        "sticky": "0.25",
        "episodic_life": "0",
        "max_steps": "27000",
        "hide": "",
    },
}
DEFAULTS["hackatari"] = dict(DEFAULTS["ocatari"], modifs="")


def parse_spec(text):
    """``family:id,key=value,...`` as ``(family, id, params)`` with the family's defaults filled in."""
    family, _, rest = text.partition(":")
    if family not in DEFAULTS:
        raise ValueError("`%s` is not an external family (gym, ocatari, hackatari)" % family)
    items = rest.split(",")
    env_id, params = items[0], dict(DEFAULTS[family])
    for item in items[1:]:
        key, _, value = item.partition("=")
        params[key] = value
    params.pop("best_return", None)  # orla's own: the normalised score's upper end
    return family, env_id, params


def build(text):
    """The preprocessed environment ``text`` names."""
    from orla.atari import GymSource, OcAtariSource, Preprocess

    family, env_id, p = parse_spec(text)
    if family == "gym":
        source = GymSource(env_id, int(p["max_steps"]))
        extra = {}
    else:
        modifs = None
        if family == "hackatari":
            modifs = [m for m in p["modifs"].split("+") if m]
        hidden = [c for c in p["hide"].split("+") if c]
        source = OcAtariSource(env_id, float(p["sticky"]), modifs, hidden)
        extra = dict(
            noop_max=int(p["noop_max"]),
            episodic_life=p["episodic_life"] == "1",
            max_steps=int(p["max_steps"]),
        )
    return Preprocess(source, int(p["width"]), int(p["height"]), frameskip=int(p["frameskip"]), **extra)


class Channel:
    """Length-prefixed messages over the process's original stdin and stdout."""

    def __init__(self):
        self.out = os.fdopen(os.dup(1), "wb")
        # Whatever the environment prints must not reach the protocol stream.
        os.dup2(2, 1)
        sys.stdout = sys.stderr
        self.inp = sys.stdin.buffer

    def send(self, kind, body):
        self.out.write(struct.pack("<IB", len(body) + 1, kind))
        self.out.write(body)
        self.out.flush()

    def receive(self):
        """``(kind, body)``, or ``None`` when orla closed the pipe."""
        head = self.inp.read(4)
        if len(head) < 4:
            return None
        (length,) = struct.unpack("<I", head)
        body = self.inp.read(length)
        if length == 0 or len(body) < length:
            return None
        return body[0], body[1:]


def observation(frame, objects, reward=0.0, terminated=False, truncated=False):
    head = struct.pack("<fBBH", reward, int(terminated), int(truncated), len(objects))
    boxes = b"".join(struct.pack("<Bffff", t, x0, y0, x1, y1) for t, x0, y0, x1, y1 in objects)
    return head + boxes + frame.tobytes()


def serve(text, channel):
    env = build(text)
    source = env.source
    channel.send(
        HELLO,
        json.dumps(
            {
                "protocol": PROTOCOL_VERSION,
                "action_names": source.action_names,
                "type_names": source.type_names,
                "agent_type": source.agent_type,
                "width": env.width,
                "height": env.height,
            }
        ).encode(),
    )
    while True:
        message = channel.receive()
        if message is None:
            return
        kind, body = message
        if kind == RESET:
            (seed,) = struct.unpack("<Q", body)
            frame, objects = env.reset(seed)
            channel.send(OBSERVATION, observation(frame, objects))
        elif kind == STEP:
            (action,) = struct.unpack("<I", body)
            frame, objects, reward, terminated, truncated = env.step(action)
            channel.send(OBSERVATION, observation(frame, objects, reward, terminated, truncated))
        elif kind == CLOSE:
            return
        else:
            raise ValueError("unknown request kind %d" % kind)


def main(argv):
    if len(argv) != 2:
        sys.stderr.write("usage: python -m orla.envserver SPEC\n")
        return 2
    channel = Channel()
    try:
        serve(argv[1], channel)
    except Exception as e:  # every failure reaches orla as a message naming it
        import traceback

        traceback.print_exc()
        try:
            channel.send(ERROR, ("%s: %s" % (type(e).__name__, e)).encode()[:60000])
        except OSError:
            pass
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
