#!/usr/bin/env python3
"""A complete tabow result consumer in plain Python: pyzmq + msgpack, nothing else.

Connects a SUB socket to a recognition server's results endpoint and prints
one line per result (stream, seq, label, confidence, nearest clips) and per
health message.  Exit status 0 after ``--count`` messages, 1 on timeout.

    python consumer.py tcp://127.0.0.1:5556 --count 10 --timeout 5
"""

from __future__ import annotations

import argparse
import sys

import msgpack
import zmq


def parse(data: bytes) -> tuple[str, dict]:
    """Split ``<topic> <msgpack map>``; raises ValueError on anything else."""
    topic, _, body = data.partition(b" ")
    payload = msgpack.unpackb(body, raw=False, max_bin_len=1 << 20, max_str_len=4096,
                              max_array_len=1024, max_map_len=1024)
    if not isinstance(payload, dict) or payload.get("v") != 1:
        raise ValueError("not a version 1 message")
    return topic.decode("ascii"), payload


def describe(topic: str, msg: dict) -> str:
    """One human-readable line for a result or health message."""
    if topic == "health":
        return "health " + " ".join(f"{k}={v}" for k, v in sorted(msg["counters"].items()))
    # A server before `why` does not send it: a missing one is no reason given.
    label = msg["label"] if msg["label"] is not None else f"(no action{': ' + msg['why'] if msg.get('why') else ''})"
    neighbours = ", ".join(f"{n['clip']}[{n['label']}] chi2={n['chi2']:.3f}" for n in msg["neighbors"])
    # An `end` after which no action is named says why, as a result without a label does.
    # An `end` sent as its stream ends says how it ended instead.
    reason = "".join(f" {key}={msg[key]}" for key in ("why", "ended") if msg.get(key))
    event = f" event={msg['event']}{reason}" if msg.get("event") else ""
    return (f"{msg['stream']} seq={msg['seq']} label={label} confidence={msg['confidence']:.2f}"
            f" window={msg['window'][0]}..{msg['window'][1]} latency={msg['latency_ms']:.1f}ms{event}"
            f" neighbours: {neighbours or '-'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("endpoint", nargs="?", default="tcp://127.0.0.1:5556")
    parser.add_argument("--count", type=int, default=0, help="stop after N messages (0: run forever)")
    parser.add_argument("--timeout", type=float, default=0.0, help="give up after this many idle seconds")
    parser.add_argument("--topic", action="append", default=None,
                        help="subscription prefix (repeatable; default: result. and health)")
    args = parser.parse_args(argv)

    context = zmq.Context()
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVHWM, 1000)
    for topic in args.topic or ["result.", "health"]:
        socket.setsockopt(zmq.SUBSCRIBE, topic.encode("ascii"))
    socket.connect(args.endpoint)
    timeout_ms = int(args.timeout * 1000) if args.timeout > 0 else None
    seen = 0
    try:
        while not args.count or seen < args.count:
            if not socket.poll(timeout_ms):
                print(f"timeout: no message for {args.timeout} s", file=sys.stderr)
                return 1
            data = socket.recv()
            try:
                print(describe(*parse(data)), flush=True)
            except (ValueError, KeyError, TypeError, msgpack.UnpackException) as exc:
                print(f"skipped undecodable message: {exc}", file=sys.stderr)
                continue
            seen += 1
    except KeyboardInterrupt:
        pass
    finally:
        socket.close(linger=0)
        context.term()
    return 0


if __name__ == "__main__":
    sys.exit(main())
