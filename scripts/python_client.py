#!/usr/bin/env python3
"""A markov-fdi client written with the official Python zenoh API (eclipse-zenoh).

It connects to a running diagnoser/plant (loopback by default), subscribes to
fdi/<plant>/estimate, injects a fault through the plant's control queryable, and checks
that the model-based estimate follows it. It shows that the wire format is plain JSON
usable outside Rust.

    pip install eclipse-zenoh==1.10.2
    python3 scripts/python_client.py --connect tcp/127.0.0.1:7447 --plant paper --delta 0.25

Prints '1 passed, 0 failed' and exits 0 when the estimate converges, else exits 1.
"""

import argparse
import json
import queue
import sys
import time

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--plant", default="paper")
    ap.add_argument("--prefix", default="fdi")
    ap.add_argument("--direction", default="a_row1")
    ap.add_argument("--delta", type=float, default=0.25)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds for the whole check")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    deadline = time.monotonic() + args.timeout
    estimates: "queue.Queue[dict]" = queue.Queue()

    with zenoh.open(conf) as session:
        key = f"{args.prefix}/{args.plant}/estimate"
        sub = session.declare_subscriber(
            key, lambda s: estimates.put(json.loads(s.payload.to_string()))
        )
        # Wait for a first estimate so the plant and diagnoser are known to run.
        first = estimates.get(timeout=max(0.1, deadline - time.monotonic()))
        print(f"first estimate: k={first['k']} state={first['state']}")

        command = json.dumps({"direction": args.direction, "delta": args.delta})
        from_k = None
        for reply in session.get(f"{args.prefix}/{args.plant}/control/fault", payload=command,
                                 timeout=5.0):
            if reply.ok is not None:
                ack = json.loads(reply.ok.payload.to_string())
                from_k = ack["from_k"]
                print(f"ack: {ack}")
            else:
                print(f"refused: {reply.err.payload.to_string()}")
        if from_k is None:
            print("0 passed, 1 failed")
            return 1

        # The window must hold post-fault data only: T - 1 = 22 samples after from_k.
        while time.monotonic() < deadline:
            try:
                e = estimates.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                break
            if e["k"] >= from_k + 30:
                ok = (e["state"] == "faulty" and e["direction"] == args.direction
                      and abs(e["delta_model"] - args.delta) < 1e-6)
                print(f"estimate k={e['k']}: state={e['state']} delta_model={e['delta_model']} "
                      f"delta_ann={e['delta_ann']}")
                print("1 passed, 0 failed" if ok else "0 passed, 1 failed")
                sub.undeclare()
                return 0 if ok else 1
        print("timed out waiting for the estimate\n0 passed, 1 failed")
        return 1


if __name__ == "__main__":
    sys.exit(main())
