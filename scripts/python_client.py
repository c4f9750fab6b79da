#!/usr/bin/env python3
"""A markov-fdi client written with the official Python zenoh API (eclipse-zenoh).

It connects to a running diagnoser/plant (loopback by default), subscribes to
fdi/<plant>/estimate, injects a fault through the plant's control queryable, and checks
that the model-based estimate follows it. Then, as an operator, it acknowledges the
alarm the fault raised, shelves the plant and unshelves it through the diagnoser's
fdi/<plant>/control/alarm/<operator> queryable (ack(), shelve(), unshelve() below), and
checks each answer. It shows that the wire format is plain JSON usable outside Rust.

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


def alarm_command(session, prefix, plant, operator, command, timeout=5.0):
    """Send an alarm command to every diagnoser (each fleet member applies it; the
    plant's owner answers). Returns the reply (dict); raises RuntimeError with the
    diagnoser's reason, or when none answers."""
    key = f"{prefix}/{plant}/control/alarm/{operator}"
    for reply in session.get(key, payload=json.dumps(command), target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
        raise RuntimeError(json.loads(reply.err.payload.to_string())["error"])
    raise RuntimeError(f"no diagnoser answered on {key}")


def ack(session, prefix, plant, operator, alarm_id=None, note=None):
    """Acknowledge alarm `alarm_id` of `plant` (None: every unacknowledged one)."""
    c = {"action": "ack"}
    if alarm_id is not None:
        c["id"] = alarm_id
    if note:
        c["note"] = note
    return alarm_command(session, prefix, plant, operator, c)


def shelve(session, prefix, plant, operator, seconds, note=None):
    """Shelve `plant`'s alarms for `seconds`."""
    c = {"action": "shelve", "for_s": int(seconds)}
    if note:
        c["note"] = note
    return alarm_command(session, prefix, plant, operator, c)


def unshelve(session, prefix, plant, operator):
    """End `plant`'s shelve (or out of service)."""
    return alarm_command(session, prefix, plant, operator, {"action": "unshelve"})


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--plant", default="paper")
    ap.add_argument("--prefix", default="fdi")
    ap.add_argument("--direction", default="a_row1")
    ap.add_argument("--delta", type=float, default=0.25)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds for the whole check")
    ap.add_argument("--operator", default="operator", help="the name alarm commands are sent as")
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
        alarms: "queue.Queue[dict]" = queue.Queue()
        alarm_sub = session.declare_subscriber(
            f"{args.prefix}/{args.plant}/alarm",
            lambda s: alarms.put(json.loads(s.payload.to_string())),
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
                if ok:
                    ok = check_lifecycle(session, args, alarms, deadline)
                print("1 passed, 0 failed" if ok else "0 passed, 1 failed")
                sub.undeclare()
                alarm_sub.undeclare()
                return 0 if ok else 1
        print("timed out waiting for the estimate\n0 passed, 1 failed")
        return 1


def check_lifecycle(session, args, alarms, deadline) -> bool:
    """Acknowledge the fault's alarm, shelve the plant, unshelve it: each answer right."""
    raise_ = None
    while raise_ is None and time.monotonic() < deadline:
        try:
            a = alarms.get(timeout=max(0.1, deadline - time.monotonic()))
        except queue.Empty:
            break
        if a["event"] == "raise":
            raise_ = a
    if raise_ is None:
        print("no alarm raised")
        return False
    p, op = args.plant, args.operator
    try:
        r = ack(session, args.prefix, p, op, raise_["id"], note="python client")
        print(f"ack: acknowledged={r['acknowledged']} by={r['by']}")
        ok = r["acknowledged"] == [raise_["id"]] and r["by"] == op and any(
            x["id"] == raise_["id"] and x["state"] == "acknowledged" for x in r["alarms"])
        r = shelve(session, args.prefix, p, op, 60, note="python client")
        print(f"shelve: {r['suppression']}")
        ok = ok and r["suppression"]["kind"] == "shelved" and r["suppression"]["by"] == op
        r = unshelve(session, args.prefix, p, op)
        print(f"unshelve: suppression={r['suppression']}")
        ok = ok and r["suppression"] is None
        try:
            unshelve(session, args.prefix, p, op)
            print("a second unshelve was not refused")
            ok = False
        except RuntimeError as e:
            print(f"second unshelve refused: {e}")
    except RuntimeError as e:
        print(f"alarm command failed: {e}")
        return False
    return ok


if __name__ == "__main__":
    sys.exit(main())
