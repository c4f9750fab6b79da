#!/usr/bin/env python3
"""Recovery times of markov-fdi after a diagnoser is killed with kill -9 and after its
zenoh router is killed, measured on separate OS processes on 127.0.0.1.

Topology: one zenoh router (a Python router-mode session in its own process), one
simulated plant, one diagnoser and this script's observer session, all clients of the
router. The plant holds a fault (a_row1, delta = 0.2) so that a full window is easy to
tell from a filling one: its model-based estimate is 0.2 to 1e-6, and null while the
window fills.

For each trial:
- diagnoser, warm: kill -9 the diagnoser, wait --outage-s, start it again (default
  history queries); time from its start to its first Estimate and to its first full-window
  Estimate, and the Estimates with null state in between (a cold start has T - 1 of them).
- diagnoser, cold: the same with `--history-timeout-ms 0` (no history queries).
- router: kill -9 the router, wait --outage-s, start a new one on the same port; time from
  its start to the first Estimate after the outage, and whether that one is a full window.

    pip install eclipse-zenoh==1.10.2
    python3 scripts/restart_figures.py [--trials 3] [--rate-hz 1000] [--outage-s 1]

Prints one Markdown table (medians over the trials, and the worst) and exits 0, or exits 1
when a trial fails its check (a warm restart whose first Estimate is not a full window
with the right delta, or a router restart after which the stream does not come back).
"""

import argparse
import json
import os
import queue
import signal
import socket
import statistics
import subprocess
import sys
import time

import zenoh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "markov-fdi")
CONFIG = os.path.join(ROOT, "config", "paper.toml")
MODEL = os.path.join(ROOT, "target", "bench-models", "paper.json")
DELTA = 0.2

ROUTER = """
import json, signal, sys, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/enabled", "false")
c.insert_json5("scouting/delay", "0")
s = zenoh.open(c)
print("up", flush=True)
signal.sigwait([signal.SIGTERM, signal.SIGINT])
"""


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def start_router(endpoint: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], stdout=subprocess.PIPE)
    line = p.stdout.readline().decode().strip()
    if line != "up":
        raise SystemExit(f"router did not start: {line!r}")
    return p


def kill9(p: subprocess.Popen) -> None:
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)


def client_config(endpoint: str) -> zenoh.Config:
    """A loopback client session of `endpoint`'s router: no scouting, no listener."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


class Observer:
    """The script's client session: estimates of plant p1 with their arrival times."""

    def __init__(self, endpoint: str):
        c = client_config(endpoint)
        c.insert_json5("connect/retry",
                       "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}")
        self.session = zenoh.open(c)
        self.q: "queue.Queue[tuple[float, dict]]" = queue.Queue()
        self.sub = self.session.declare_subscriber(
            "fdi/p1/estimate",
            lambda s: self.q.put((time.monotonic(), json.loads(s.payload.to_string()))))

    def drain(self) -> None:
        while True:
            try:
                self.q.get_nowait()
            except queue.Empty:
                return

    def next(self, deadline: float) -> "tuple[float, dict]":
        return self.q.get(timeout=max(0.01, deadline - time.monotonic()))

    def inject(self, delta: float) -> dict:
        cmd = json.dumps({"direction": "a_row1", "delta": delta})
        for reply in self.session.get("fdi/p1/control/fault", payload=cmd, timeout=5.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
            raise SystemExit(f"command refused: {reply.err.payload.to_string()}")
        raise SystemExit("no plant answered the command")


def full(e: dict) -> bool:
    return e["state"] is not None and e["delta_model"] is not None \
        and abs(e["delta_model"] - DELTA) < 1e-6


def after(obs: Observer, t0: float, patience: float = 20.0) -> dict:
    """From t0: first Estimate (time, k), first full-window one (time, k), nulls between."""
    deadline = t0 + patience
    first = None
    nulls = 0
    while True:
        try:
            t, e = obs.next(deadline)
        except queue.Empty:
            return {"first": first, "full": None, "nulls": nulls}
        if t < t0:
            continue
        if first is None:
            first = (t - t0, e["k"], full(e))
        if full(e):
            return {"first": first, "full": (t - t0, e["k"]), "nulls": nulls}
        if e["state"] is None:
            nulls += 1


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--outage-s", type=float, default=1.0)
    args = ap.parse_args()

    subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    # Trained again when the binary is newer (the model file's schema may have changed).
    if not os.path.exists(MODEL) or os.path.getmtime(MODEL) < os.path.getmtime(BIN):
        os.makedirs(os.path.dirname(MODEL), exist_ok=True)
        subprocess.run([BIN, "train", "--config", CONFIG, "--out", MODEL, "--quiet"],
                       check=True, stdout=subprocess.DEVNULL)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    net = ["--mode", "client", "--connect", endpoint]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}

    def diagnoser(extra=()):
        return subprocess.Popen([BIN, "diagnose", "--config", CONFIG, "--model", MODEL,
                                 *net, *extra], **quiet)

    router = start_router(endpoint)
    obs = Observer(endpoint)
    plant = subprocess.Popen([BIN, "plant", "--config", CONFIG, "--name", "p1", "--rate-hz",
                              str(args.rate_hz), "--no-wait", *net], **quiet)
    diag = diagnoser()
    rows = {"diagnoser, warm": [], "diagnoser, cold": [], "router": []}
    failed = False
    try:
        # A full window of the faulty plant before the first trial.
        deadline = time.monotonic() + 20
        while obs.next(deadline)[1]["state"] is None:
            pass
        obs.inject(DELTA)
        while not full(obs.next(deadline)[1]):
            pass
        for _ in range(args.trials):
            for name, extra in (("diagnoser, warm", ()),
                                ("diagnoser, cold", ("--history-timeout-ms", "0"))):
                kill9(diag)
                time.sleep(args.outage_s)  # the outage being measured
                obs.drain()
                t0 = time.monotonic()
                diag = diagnoser(extra)
                r = after(obs, t0)
                rows[name].append(r)
                if name.endswith("warm") and not (r["first"] and r["first"][2]):
                    failed = True
            # Leave a warm diagnoser running for the router trial.
            kill9(diag)
            diag = diagnoser()
            r = after(obs, time.monotonic())
            kill9(router)
            time.sleep(args.outage_s)
            obs.drain()
            t0 = time.monotonic()
            router = start_router(endpoint)
            r = after(obs, t0)
            rows["router"].append(r)
            if r["first"] is None:
                failed = True
    finally:
        for p in (plant, diag):
            p.send_signal(signal.SIGTERM)
        for p in (plant, diag):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        router.send_signal(signal.SIGTERM)
        router.wait(timeout=10)

    def ms(xs):
        xs = [x for x in xs if x is not None]
        if not xs:
            return "—"
        return f"{statistics.median(xs) * 1e3:.0f} (worst {max(xs) * 1e3:.0f})"

    print(f"{args.trials} trials, plant at {args.rate_hz:g} samples/s, outage {args.outage_s:g} s,"
          f" T = 23 (config/paper.toml)\n")
    print("| restart | to first Estimate, ms | to first full-window Estimate, ms "
          "| null Estimates before it | first Estimate a full window |")
    print("|---|---|---|---|---|")
    for name, rs in rows.items():
        firsts = [r["first"][0] if r["first"] else None for r in rs]
        fulls = [r["full"][0] if r["full"] else None for r in rs]
        nulls = [r["nulls"] for r in rs]
        ok = sum(1 for r in rs if r["first"] and r["first"][2])
        print(f"| {name} | {ms(firsts)} | {ms(fulls)} | {statistics.median(nulls):.0f} "
              f"(max {max(nulls)}) | {ok} of {len(rs)} |")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
