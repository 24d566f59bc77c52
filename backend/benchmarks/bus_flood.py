"""A flood of bus commands from one watcher, for `bench serve` and the tests: wrong-token `cmd/login` queries
sent as fast as one zenoh client can (or spread over a given time), replies ignored.

    python -m backend.benchmarks.bus_flood CONFIG_JSON KEY COUNT SECONDS   # prints {"sent": n, "seconds": s}
"""

from __future__ import annotations

import json
import sys
import time

WRONG_LOGIN = json.dumps({"session_token": None, "command": {"token": "a-wrong-token", "name": "flood"}})


def flood(config: dict, key: str, count: int, seconds: float = 0.0, payload: str = WRONG_LOGIN) -> dict:
    """Send `count` queries on `key` from a client opened with `config`, no faster than over `seconds`."""
    import zenoh

    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
        querier = session.declare_querier(key, timeout=5.0)
        t0 = time.monotonic()
        for i in range(count):
            querier.get(lambda _reply: None, payload=payload)
            if seconds > 0 and i % 500 == 499:
                time.sleep(max(0.0, t0 + seconds * (i + 1) / count - time.monotonic()))
        took_s = time.monotonic() - t0
        time.sleep(0.5)  # the last replies come back before the session closes
    return {"sent": count, "seconds": round(took_s, 2)}


def main(argv: list[str]) -> int:
    config, key, count, seconds = json.loads(argv[0]), argv[1], int(argv[2]), float(argv[3])
    print(json.dumps(flood(config, key, count, seconds)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
