"""A Zenoh client no orla code wrote (eclipse-zenoh, the Python binding): it joins a secure
router with the credentials given and puts each message given, then exits.

    python hostile_client.py ENDPOINT KEYS_DIR KIND KEY=PAYLOAD...

Prints `opened` once the session is up and `put KEY` after each put, so the Rust test
(transport/tests/secure.rs) can tell a refused put from a client that never connected. Exit
status 3: the session did not open.
"""

import json
import pathlib
import sys
import time

import zenoh


def main() -> int:
    endpoint, keys, kind, *puts = sys.argv[1:]
    keys = pathlib.Path(keys)
    config = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 3000},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(keys / "ca.pem"),
                    "enable_mtls": True,
                    "connect_certificate": str(keys / f"{kind}.pem"),
                    "connect_private_key": str(keys / f"{kind}.key"),
                }
            },
            "auth": {"usrpwd": {"user": kind, "password": (keys / f"{kind}.password").read_text().strip()}},
        },
    }
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except Exception as e:  # the binding raises its own ZError
        print(f"not opened: {e}", flush=True)
        return 3
    print("opened", flush=True)
    # Repeat for a while: declarations take a moment to reach the router.
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        for item in puts:
            key, payload = item.split("=", 1)
            session.put(key, payload.encode())
        time.sleep(0.1)
    for item in puts:
        print(f"put {item.split('=', 1)[0]}", flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
