"""Two sources under one stream name, told apart by their seq lines (engine/shared_names.py)."""

from __future__ import annotations

import pytest

from tabow.engine.shared_names import SharedNames

DT = 1 / 30


def dropped(arrivals):
    """Which of ``arrivals`` ((seq, time) in arrival order, one stream) are taken for another source's."""
    names = SharedNames()
    return [names.is_other_source("cam/0", seq, t) for seq, t in arrivals]


def test_two_cameras_a_few_seconds_apart_keep_one_line_each():
    # Started 3 s apart: their seqs are 90 apart, within the steps a line may skip.
    arrivals = [a for k in range(300) for a in ((1000 + k, k * DT), (1090 + k, k * DT + 0.001))]
    out = dropped(arrivals)
    # After a few back and forth, one camera's line is followed and every frame of the other's dropped.
    assert sum(out) >= 290 and len(set(out[10::2])) == len(set(out[11::2])) == 1 and out[10] != out[11]


def test_one_wild_seq_does_not_shut_the_source_out():
    arrivals = [(100 + k, k * DT) for k in range(100)] + [(999_999, 100 * DT)] + \
        [(200 + k, (101 + k) * DT) for k in range(100)]
    assert not any(dropped(arrivals))


def test_the_line_left_is_followed_again_once_the_followed_source_falls_silent():
    arrivals = []
    for k in range(300):
        if k < 90:  # the first camera is unplugged at 3 s, without an end of stream
            arrivals.append((1000 + k, k * DT))
        arrivals.append((5000 + k, k * DT + 0.001))
    out = dropped(arrivals)
    # While the first is live the second's frames (its first two, seen off by the first, aside) are dropped; half a
    # second after the first falls silent the second's line is followed.
    assert all(out[5:180:2]) and not any(out[:180:2]) and not any(out[-190:])


def test_a_restarted_sources_late_frames_are_dropped_and_its_new_line_followed(caplog):
    arrivals = [(k, k * DT) for k in range(200)] + [(0, 200 * DT)] + \
        [(seq, 200 * DT + 0.001 * seq) for seq in (197, 198, 199)] + [(k, (201 + k) * DT) for k in range(1, 100)]
    out = dropped(arrivals)
    assert out[201:204] == [True] * 3 and not any(out[:201]) and not any(out[204:])
    assert "two sources" not in caplog.text


@pytest.mark.parametrize("seqs", [
    [*range(50), *(s for s in range(200) if s != 49)],  # a restart, its new run losing the old run's last seq
    [*range(99), 1_000_099, 99, *range(1_000_100, 1_000_300)],  # renumbered, one frame of the old late
    [*range(100), *range(110, 131), *range(100, 110), *range(131, 400)],  # frames 31 late
    [*range(100), 999_999, *range(100, 300)],  # one wild seq
])
def test_no_frame_of_a_single_source_is_taken_for_another_sources(seqs, caplog):
    assert not any(dropped([(seq, k * DT) for k, seq in enumerate(seqs)]))
    assert "two sources" not in caplog.text


def test_three_sources_under_one_name_are_not_told_apart():
    # Each frame starts a line of its own, as before: nothing is dropped, nor wrongly taken for one source.
    arrivals = [(base + k, k * DT) for k in range(100) for base in (1000, 5000, 9000)]
    assert not any(dropped(arrivals))
