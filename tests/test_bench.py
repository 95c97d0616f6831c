"""`tabow bench --quick --json`: every section runs and the JSON holds the figures the README quotes."""

from __future__ import annotations

import json
import subprocess
import sys


def test_quick_bench_writes_the_documented_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "tabow.tools.cli", "bench", "--quick", "--json", str(out),
                           "--hz", "120", "--streams", "2"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "| per frame per stream (engine) |" in proc.stdout
    assert "generated motion" in proc.stdout
    result = json.loads(out.read_text())
    for section, key in [("per_frame", "median_us"), ("per_frame", "p99_us"), ("per_frame", "recompute_ratio"),
                         ("decision", "p99_us"), ("replay", "frames_per_s"), ("train", "total_s"),
                         ("memory", "per_stream_kb")]:
        value = result[section][key]
        assert isinstance(value, float) and value > 0, (section, key, value)
    assert result["per_frame"]["median_us"] <= result["per_frame"]["p99_us"]
    assert set(result["per_frame"]["stages"]) >= {"codeword", "standardise + velocity"}
    [run] = result["e2e"]
    assert {"hz", "streams", "p50_ms", "p99_ms", "drops"} <= set(run)
    assert (run["hz"], run["streams"]) == (120.0, 2)
    assert isinstance(run["drops"], int) and run["results"] > 0
    assert result["conditions"]["cpus"] >= 1 and result["conditions"]["w"] == 32
    assert [row["atoms"] for row in result["decision"]["sizes"]] == [50, 200]


def test_bench_refuses_an_unknown_section():
    proc = subprocess.run([sys.executable, "-m", "tabow.tools.cli", "bench", "--only", "nothing"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "invalid choice" in proc.stderr
