#!/usr/bin/env python3
"""Recovery of a journaling diagnoser after kill -9, on separate OS processes on
127.0.0.1: a `markov-fdi router`, one `plant --count P` process whose plants are all
faulty from their first sample (so that every plant holds an active alarm), one
`diagnose --journal FILE`, and this script's observer session, all clients of the router.

For each trial: wait until every plant's alarm is active, kill -9 the diagnoser, wait
--outage-s, start it again on the same journal, and time from its start
- to its status queryable's first answer (the journal opened and the alarm book restored:
  the status's `alarms.unacknowledged` then counts the plants' alarms);
- to every plant served again with its alarm continued (its counters show samples
  processed by the new process and its active alarm carries the id it had before);
and count the raises on the bus after the restart (0: every alarm continued, none raised
anew) and the journal's size on disk.

    pip install eclipse-zenoh==1.10.2
    python3 scripts/journal_recovery.py [--plants 200] [--rate-hz 10] [--trials 3] [--outage-s 1]

Prints one Markdown table and exits 0, or exits 1 when a trial fails its check (a raise
after the restart, an alarm not continued, no recovery within the patience).
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from restart_figures import client_config, free_port  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "markov-fdi")
PATIENCE = 60.0


def kill9(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
        p.wait()


class Observer:
    """A client session: the raises it sees on fdi/*/alarm, and the diagnoser's status."""

    def __init__(self, endpoint: str):
        self.session = zenoh.open(client_config(endpoint))
        self.lock = threading.Lock()
        self.raises = []  # (time, plant, id)
        self.sub = self.session.declare_subscriber("fdi/*/alarm", self._alarm)

    def _alarm(self, s) -> None:
        a = json.loads(s.payload.to_string())
        if a["event"] == "raise":
            with self.lock:
                self.raises.append((time.monotonic(), str(s.key_expr).split("/")[1], a["id"]))

    def raises_after(self, t0: float) -> list:
        with self.lock:
            return [r for r in self.raises if r[0] >= t0]

    def status(self, timeout: float = 1.0):
        for reply in self.session.get("fdi/_diagnoser/diagnoser/status", timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_string())
        return None


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=200)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--outage-s", type=float, default=1.0)
    args = ap.parse_args()
    if not os.path.exists(BIN):
        print(f"build first: cargo build --release ({BIN} missing)", file=sys.stderr)
        return 1
    work = tempfile.mkdtemp(prefix="fdi-journal-recovery-")
    config = os.path.join(work, "faulty.toml")
    with open(os.path.join(ROOT, "config", "paper.toml")) as f:
        text = f.read()
    with open(config, "w") as f:
        f.write(text + '\n[[schedule]]\nfault = "a_row1"\nstart = 0\ndelta = 0.2\n')
    model = os.path.join(work, "model.json")
    subprocess.run([BIN, "train", "--config", config, "--out", model, "--quiet"], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = os.path.join(work, "journal.sqlite")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    client = ["--mode", "client", "--connect", endpoint]
    log = open(os.path.join(work, "processes.log"), "w")
    router = subprocess.Popen([BIN, "router", "--listen", endpoint], stdout=log, stderr=log)
    procs = [router]
    obs = None

    def diagnoser():
        return subprocess.Popen([BIN, "diagnose", "--config", config, "--model", model,
                                 "--journal", journal] + client, stdout=log, stderr=log)

    try:
        time.sleep(0.5)  # the router's listener (the clients retry until it is up)
        obs = Observer(endpoint)
        d = diagnoser()
        procs.append(d)
        plant = subprocess.Popen([BIN, "plant", "--config", config, "--name", "r", "--count",
                                  str(args.plants), "--rate-hz", str(args.rate_hz)] + client,
                                 stdout=log, stderr=log)
        procs.append(plant)
        rows = []
        failed = False
        for trial in range(1, args.trials + 1):
            # Every plant's alarm active: its id.
            deadline = time.monotonic() + PATIENCE
            ids = {}
            while len(ids) < args.plants:
                st = obs.status()
                if st and st.get("plants"):
                    ids = {p: c["active_alarm"]["id"] for p, c in st["plants"].items()
                           if c.get("active_alarm")}
                if time.monotonic() > deadline:
                    print(f"trial {trial}: only {len(ids)} alarms active", file=sys.stderr)
                    return 1
                time.sleep(0.05)
            kill9(d)
            time.sleep(args.outage_s)
            t0 = time.monotonic()
            d = diagnoser()
            procs.append(d)
            t_status = restored = t_all = None
            deadline = t0 + PATIENCE
            while t_all is None and time.monotonic() < deadline:
                st = obs.status(timeout=0.5)
                now = time.monotonic()
                if st is None:
                    continue
                if t_status is None:
                    t_status = now - t0
                    restored = st["alarms"]["unacknowledged"]
                plants = st.get("plants") or {}
                back = [p for p, c in plants.items()
                        if c["processed"] > 0 and c.get("active_alarm")
                        and c["active_alarm"]["id"] == ids.get(p)]
                if len(back) == args.plants:
                    t_all = now - t0
                else:
                    time.sleep(0.02)
            raises = obs.raises_after(t0)
            size = sum(os.path.getsize(journal + s) for s in ("", "-wal")
                       if os.path.exists(journal + s))
            entries = (st or {}).get("journal", {}).get("entries")
            ok = t_all is not None and not raises and restored == args.plants
            failed |= not ok
            rows.append((trial, t_status, restored, t_all, len(raises), entries, size, ok))
        print(f"| trial | plants | status answers after (ms) | alarms restored from the journal "
              f"| every plant continued after (ms) | raises after the restart | journal entries "
              f"| journal on disk |")
        print("|---|---|---|---|---|---|---|---|")
        ms = lambda t: "-" if t is None else f"{t * 1e3:.0f}"
        for (trial, t_status, restored, t_all, raises, entries, size, ok) in rows:
            print(f"| {trial} | {args.plants} | {ms(t_status)} | {restored} | {ms(t_all)} | "
                  f"{raises} | {entries} | {size / 1e6:.2f} MB |" + ("" if ok else " FAILED"))
        return 1 if failed else 0
    finally:
        if obs is not None:
            obs.sub.undeclare()
            obs.session.close()
        for p in reversed(procs):
            kill9(p)
        log.close()


if __name__ == "__main__":
    sys.exit(main())
