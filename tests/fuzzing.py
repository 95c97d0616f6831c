"""Hypothesis strategies that mutate real inputs, and a guard that turns a huge allocation into a failure."""

from __future__ import annotations

import re
import resource
from contextlib import contextmanager

from hypothesis import strategies as st

# Tokens that break parsers: non-numbers, overflow, denormals, separators, control and non-ASCII bytes.
NASTY_TOKENS = [
    b"", b"nan", b"NaN", b"inf", b"-inf", b"1e400", b"-1e400", b"4.9e-324", b"-0", b"0", b"1", b"-1",
    b"99999999999999999999999", b"0x10", b"1,5", b"\x00", b"\xff\xfe", b"\xc3\xa9", b";", b":", b"#",
    b"G", b"G99", b"begin", b"end", b":root", b":bonedata", b"\t", b"\r",
]
_TOKEN = re.compile(rb"[^\s,;]+")
_OPS = ("flip", "cut", "insert", "delete", "token", "duplicate-line", "drop-line")


@st.composite
def mutated(draw, seed: bytes, max_ops: int = 4) -> bytes:
    """``seed`` after 1..max_ops random edits: bit flips, cuts, insertions, token swaps, line edits."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(_OPS))
        at = draw(st.integers(0, max(0, len(data) - 1)))
        if op == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del data[at:]
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16) | st.sampled_from(NASTY_TOKENS))
        elif op == "delete":
            del data[at:at + draw(st.integers(1, 64))]
        elif op == "token":
            tokens = list(_TOKEN.finditer(data))
            if tokens:
                m = tokens[draw(st.integers(0, len(tokens) - 1))]
                data[m.start():m.end()] = draw(st.sampled_from(NASTY_TOKENS))
        else:
            lines = bytes(data).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i + 1] = [lines[i]] * 2 if op == "duplicate-line" else []
            data = bytearray(b"\n".join(lines))
    return bytes(data)


def _vm_size() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize in /proc/self/status")


@contextmanager
def allocation_cap(headroom_bytes: int = 1 << 30):
    """Address space capped at its current size plus ``headroom_bytes``: a huge allocation raises MemoryError."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_size() + headroom_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY else min(limit, hard), hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
