#!/usr/bin/env python3
"""Draw docs/figures/architecture.svg: the architecture of markov-fdi, drawn once.

    python3 scripts/architecture_figure.py [OUT.svg]     (default: docs/figures/architecture.svg)

A sample's way, bus to bus (bus -> diagnoser router -> worker -> wire decode ->
Estimator::push: window, ident, Markov, residue, detection, fit, network -> Estimate /
Alarm -> bus), the offline tools (commission, training -> model file) and the module
groups of src/ (numeric, estimator, offline, service, message, config,
cli). Plain Python 3, no packages; the output is deterministic, so a
changed figure shows as a diff.
"""

import sys
from pathlib import Path
from xml.sax.saxutils import escape

W, H = 1000, 700
FONT = "font-family='DejaVu Sans, Helvetica, Arial, sans-serif'"

# Colours per group (fill, stroke).
ONLINE = ("#e8f1fb", "#2f6db5")
SERVICE = ("#eaf6ea", "#2e7d32")
OFFLINE = ("#fdf1e3", "#c0661b")
MESSAGE = ("#f3eafa", "#7b3fa8")
PLAIN = ("#f4f4f4", "#555555")

out = []


def box(x, y, w, h, colours, title, lines=(), size=13, bold=True, rx=6):
    fill, stroke = colours
    out.append(
        f"<rect x='{x}' y='{y}' width='{w}' height='{h}' rx='{rx}' "
        f"fill='{fill}' stroke='{stroke}' stroke-width='1.5'/>"
    )
    weight = " font-weight='bold'" if bold else ""
    ty = y + 18 if lines else y + h / 2 + size / 2 - 2
    out.append(
        f"<text x='{x + w / 2}' y='{ty}' text-anchor='middle' font-size='{size}'{weight} "
        f"{FONT}>{escape(title)}</text>"
    )
    for i, line in enumerate(lines):
        out.append(
            f"<text x='{x + w / 2}' y='{y + 36 + 14 * i}' text-anchor='middle' "
            f"font-size='11' {FONT}>{escape(line)}</text>"
        )


def arrow(x1, y1, x2, y2, label=None, dy=-6, dashed=False):
    dash = " stroke-dasharray='5,4'" if dashed else ""
    out.append(
        f"<line x1='{x1}' y1='{y1}' x2='{x2}' y2='{y2}' stroke='#333' "
        f"stroke-width='1.5' marker-end='url(#head)'{dash}/>"
    )
    if label:
        out.append(
            f"<text x='{(x1 + x2) / 2}' y='{(y1 + y2) / 2 + dy}' text-anchor='middle' "
            f"font-size='10' fill='#333' {FONT}>{escape(label)}</text>"
        )


def text(x, y, s, size=12, anchor="start", bold=False, colour="#222"):
    weight = " font-weight='bold'" if bold else ""
    out.append(
        f"<text x='{x}' y='{y}' text-anchor='{anchor}' font-size='{size}' fill='{colour}'"
        f"{weight} {FONT}>{escape(s)}</text>"
    )


def draw():
    out.append(
        f"<svg xmlns='http://www.w3.org/2000/svg' width='{W}' height='{H}' "
        f"viewBox='0 0 {W} {H}'>"
    )
    out.append(
        "<defs><marker id='head' markerWidth='10' markerHeight='8' refX='9' refY='4' "
        "orient='auto'><path d='M0,0 L10,4 L0,8 z' fill='#333'/></marker></defs>"
    )
    out.append(f"<rect width='{W}' height='{H}' fill='white'/>")
    text(20, 28, "markov-fdi: a sample's way, bus to bus", size=16, bold=True)

    # --- The online path (top): bus -> router -> worker -> decode -> push -> bus.
    box(20, 60, 150, 62, MESSAGE, "bus (zenoh)", ["<prefix>/<plant>/io", "IoSample or a batch"])
    box(215, 60, 160, 62, SERVICE, "diagnoser router", ["zenoh callback: finds", "the plant, counts"])
    box(470, 60, 140, 62, SERVICE, "worker thread", ["the plant's own,", "one of N"])
    box(660, 60, 150, 62, SERVICE, "wire decode", ["service::wire", "into reused buffers"])
    arrow(170, 91, 215, 91)
    arrow(375, 91, 470, 91, "bounded queue", dy=-8)
    arrow(610, 91, 660, 91)

    # Estimator::push with its steps.
    px, py, pw, ph = 20, 160, 960, 120
    box(px, py, pw, ph, ONLINE, "", rx=10)
    text(px + 12, py + 20, "Estimator::push  (src/estimator on src/numeric: per sample, no I/O, no allocation once the shapes are set)",
         size=13, bold=True)
    steps = [
        ("window", ["T + 1 samples", "G = H Hᵀ slid"]),
        ("ident", ["tracked subspace", "or batch SVD"]),
        ("Markov", ["h_k = C A^(k−1) B"]),
        ("residue", ["R = h − h_nominal"]),
        ("detection", ["state, score,", "raise / clear"]),
        ("fit", ["δ̂ per direction,", "isolation"]),
        ("network", ["K:10:1 net, δ̂_ann"]),
    ]
    sw, gap = 116, 21
    x = px + 15
    for i, (name, lines) in enumerate(steps):
        box(x, py + 38, sw, 66, ONLINE, name, lines, size=12)
        if i + 1 < len(steps):
            arrow(x + sw, py + 71, x + sw + gap, py + 71)
        x += sw + gap
    arrow(735, 122, 735, 160)

    # Out: Estimate / Alarm -> outbox -> bus.
    box(580, 310, 160, 62, MESSAGE, "Estimate / Alarm", ["message: typed,", "schema version 1"])
    box(830, 310, 150, 62, MESSAGE, "bus (zenoh)", ["…/estimate, …/alarm", "(+ dashboard, /metrics)"])
    arrow(660, 280, 660, 310)
    arrow(740, 341, 830, 341, "outbox, publisher", dy=-8)

    # --- Offline (middle left): commission, training -> model file -> Estimator::new.
    text(20, 312, "offline (src/offline)", size=13, bold=True, colour=OFFLINE[1])
    box(20, 322, 130, 50, PLAIN, "healthy record", ["data file"], size=12)
    box(180, 322, 130, 50, OFFLINE, "commission", ["order, faults, T"], size=12)
    box(340, 322, 110, 50, PLAIN, "plant config", ["TOML (src/config)"], size=12)
    arrow(150, 347, 180, 347)
    arrow(310, 347, 340, 347)
    box(180, 392, 130, 50, OFFLINE, "training", ["sbt, train, calibrate"], size=12)
    box(340, 392, 110, 50, PLAIN, "model file", ["JSON"], size=12)
    arrow(395, 372, 260, 392, dashed=True)
    arrow(310, 417, 340, 417)
    out.append("<line x1='450' y1='417' x2='520' y2='417' stroke='#333' stroke-width='1.5'/>")
    arrow(520, 417, 520, 280)
    text(528, 412, "loaded by Estimator::new", size=10)

    # --- Module groups (bottom).
    text(20, 482, "the folders of src/ (imports run one way, left to right below: nothing but service knows zenoh or tokio)",
         size=13, bold=True)
    groups = [
        ("src/numeric", ONLINE, ["pure core: linalg,", "model, window,", "ident, residue,",
                                 "fault, nn, sim,", "excitation"]),
        ("src/message", MESSAGE, ["the wire contract:", "every payload, typed", "(docs/messages.md)"]),
        ("src/config", PLAIN, ["validated TOML:", "plant, faults, sizes"]),
        ("src/estimator", ONLINE, ["per sample: detect,", "sequential, fit,", "network features,",
                                   "the model file"]),
        ("src/offline", OFFLINE, ["data, validation,", "commission,", "training, recorded,",
                                  "report"]),
        ("src/service", SERVICE, ["the zenoh shell:", "diagnoser, plant,", "client, wire, http,",
                                  "keys, loadgen"]),
        ("src/cli", PLAIN, ["the binary:", "arguments and", "printing (anyhow", "only here)"]),
    ]
    gx, gw = 20, 128
    for name, colours, lines in groups:
        box(gx, 496, gw, 100, colours, name, lines, size=13)
        gx += gw + 10
    text(20, 625, "Read on: docs/architecture.md (module by module), docs/messages.md (the topics' payloads),",
         size=11, colour="#444")
    text(20, 641, "docs/service.md (the diagnoser's threads and queues), docs/detection.md (detection, fit, network).",
         size=11, colour="#444")
    text(20, 670, "Drawn by scripts/architecture_figure.py.", size=10, colour="#777")
    out.append("</svg>")


def main():
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "docs/figures/architecture.svg"
    draw()
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text("\n".join(out) + "\n", encoding="utf-8")
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
